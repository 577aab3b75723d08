"""Several runs in one compiled program: the seeds of a multi-seed run, trials of other hyperparameters."""

import json

import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.cli.common import CliError, parse_seeds
from norml.errors import ConfigError
from norml.run_dir import RunDir, RunDirError
from norml.training.loggers import is_timing_key
from norml.training.train import train

SMALL = dict(iterations=8, num_tasks=4, rollouts_per_task=5, eval_every=4, eval_tasks=3, checkpoint_every=4)


@pytest.mark.slow
def test_seed_s_of_a_vmapped_run_equals_a_single_run_with_seed_s(tmp_path, small_config):
    multi = train([small_config(SMALL, seed=s) for s in (0, 5)], tmp_path / "multi")
    for seed, result in zip([0, 5], multi, strict=True):
        single = train(small_config(SMALL, seed=seed))
        for key in ("pre_return", "post_return", "outer_loss", "eval_post_return"):
            a = [m[key] for m in result.metrics if key in m]
            b = [m[key] for m in single.metrics if key in m]
            # the same random streams; vmapped matmuls sum in another order (float32 rounding)
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4, err_msg=key)
        assert [m["env_steps"] for m in result.metrics] == [m["env_steps"] for m in single.metrics]
    # and the seeds really differ
    assert multi[0].metrics[-1]["post_return"] != multi[1].metrics[-1]["post_return"]
    for seed in (0, 5):
        run = tmp_path / "multi" / f"seed_{seed}"
        assert json.loads((run / "config.json").read_text())["config"]["seed"] == seed
        assert run_dir.available(run) == [4, 8]


@pytest.mark.slow
def test_cli_seeds_and_resume_together(tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "train",
        "--env",
        "point-shaped",
        "--algo",
        "maml",
        "--seeds",
        "1-2",
        "--iterations",
        "8",
        "--num-tasks",
        "2",
        "--rollouts-per-task",
        "3",
        "--checkpoint-every",
        "4",
        "--eval-every",
        "0",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    full = {s: (out / f"seed_{s}" / "metrics.jsonl").read_text() for s in (1, 2)}

    def strip(text):
        return [{k: v for k, v in json.loads(line).items() if not is_timing_key(k)} for line in text.splitlines()]

    for s in (1, 2):  # both seeds died after their checkpoint at 4
        d = out / f"seed_{s}" / "checkpoints"
        (d / "latest").write_text("step_000004")
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    for s in (1, 2):
        assert strip((out / f"seed_{s}" / "metrics.jsonl").read_text()) == strip(full[s])
    assert "seed 2: training pre_return" in capsys.readouterr().out  # no held-out evaluation (eval_every 0)
    assert main(args) == 2  # the seed directories exist now: refused without --force
    assert "already holds a run" in capsys.readouterr().err


def test_seed_lists_parse_and_bad_ones_are_refused():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3,1,7") == [3, 1, 7]
    assert parse_seeds("1-2,5") == [1, 2, 5]
    for bad in ("", "a-b", "2,2", "-1", "4-2"):
        with pytest.raises(CliError):
            parse_seeds(bad)


@pytest.mark.slow
def test_trials_of_other_hyperparameters_train_together_each_with_its_own(small_config):
    """A sweep's trials on the runs axis: each run reads its own (traced) hyperparameters."""
    fields = dict(SMALL, iterations=2, eval_every=0)
    fast, slow = small_config(fields, outer_lr=2e-2), small_config(fields, outer_lr=1e-4, log_std_init=-1.0)
    together = train([fast, slow])
    for alone, result in zip((train(fast), train(slow)), together, strict=True):
        assert {k: float(v) for k, v in result.state.hyperparams._asdict().items()} == {
            k: float(v) for k, v in alone.state.hyperparams._asdict().items()
        }
        # iteration 2 samples with the parameters after each run's own first step (float32 rounding
        # of the vmapped program apart; later gradients and iterations amplify it through Adam's steps)
        for key in ("pre_return", "post_return"):
            np.testing.assert_allclose(
                [m[key] for m in result.metrics], [m[key] for m in alone.metrics], rtol=1e-3, err_msg=key
            )
        np.testing.assert_allclose(result.metrics[0]["grad_norm"], alone.metrics[0]["grad_norm"], rtol=1e-4)
    assert abs(together[0].metrics[1]["pre_return"] - together[1].metrics[1]["pre_return"]) > 1.0


def test_runs_that_need_other_programs_are_refused(small_config):
    with pytest.raises(ConfigError, match="config 1 differs from config 0 in more than its seed and hyperparameters"):
        train([small_config(SMALL), small_config(SMALL, num_tasks=2)])
    # one program could take both budgets (the schedule's length is data), but not one loop
    with pytest.raises(ConfigError, match="config 1 trains 9 iterations and config 0 8: runs trained together"):
        train([small_config(SMALL), small_config(SMALL, iterations=9)])
    with pytest.raises(ConfigError, match="at least one config"):
        train([])


def test_a_run_dir_must_fit_the_configs(tmp_path, small_config):
    with pytest.raises(RunDirError, match="seeds must be distinct"):
        RunDir(tmp_path / "run", [1, 1])
    with pytest.raises(RunDirError, match=r"2 configs for the 1 run directories"):
        train([small_config(SMALL), small_config(SMALL, seed=1)], RunDir(tmp_path / "run"))
    with pytest.raises(RunDirError, match=r"the seeds of .* are \[0, 2\], the configs' \[0, 1\]"):
        train([small_config(SMALL), small_config(SMALL, seed=1)], RunDir(tmp_path / "run", [0, 2]))
    with pytest.raises(RunDirError, match="force and resume are the RunDir's own"):
        train(small_config(SMALL), RunDir(tmp_path / "run"), force=True)
    with pytest.raises(RunDirError, match="resume needs the run directory"):
        train(small_config(SMALL), resume=True)
    assert not (tmp_path / "run").exists()  # refused before anything was written


@pytest.mark.slow
def test_a_multi_seed_run_dir_resumes_from_its_seed_directories(tmp_path, small_config):
    configs = [small_config(SMALL, iterations=4, seed=s) for s in (3, 4)]
    train(configs, RunDir(tmp_path / "run", [3, 4]))
    run = RunDir.existing(tmp_path / "run")
    assert run.resume and run.seeds == [3, 4] and run.dirs == [tmp_path / "run" / "seed_3", tmp_path / "run" / "seed_4"]
    longer = [c.replace(iterations=8) for c in configs]
    resumed = train(longer, run)
    assert [len(r.metrics) for r in resumed] == [8, 8] and [r.out_dir for r in resumed] == run.dirs
    with pytest.raises(RunDirError, match="already holds a run"):
        train(configs, RunDir(tmp_path / "run", [3, 4]))
