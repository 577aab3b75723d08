"""Several seeds in one compiled run."""

import json

import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.cli.common import CliError, parse_seeds
from norml.training.loggers import is_timing_key
from norml.training.train import train, train_seeds

SMALL = dict(iterations=8, num_tasks=4, rollouts_per_task=5, eval_every=4, eval_tasks=3, checkpoint_every=4)


def test_seed_s_of_a_vmapped_run_equals_a_single_run_with_seed_s(tmp_path, small_config):
    multi = train_seeds(small_config(SMALL), [0, 5], tmp_path / "multi")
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
