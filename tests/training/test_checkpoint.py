"""Checkpoints, resume, held-out evaluation and confidence intervals."""

import json
import pickle

import jax
import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.presets import resolve_config
from norml.statistics import mean_and_half_width
from norml.training import checkpoint, train
from norml.training.loggers import is_timing_key

SMALL = dict(
    iterations=30,
    num_tasks=4,
    rollouts_per_task=5,
    iterations_per_call=5,
    checkpoint_every=10,
    eval_every=10,
    eval_tasks=3,
)


def rows(path):
    return [
        {k: v for k, v in json.loads(line).items() if not is_timing_key(k)}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


class Crash(Exception):
    pass


# The tests of the module's uninterrupted run (a training) run on one xdist worker (`--dist loadgroup`),
# so that the module fixture is built once.
UNINTERRUPTED_GROUP = pytest.mark.xdist_group("checkpoint-uninterrupted")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, small_config):
    out = tmp_path_factory.mktemp("full") / "run"
    result = train(small_config(SMALL), out)
    return out, result


@pytest.mark.slow
@UNINTERRUPTED_GROUP
def test_resumed_run_equals_the_uninterrupted_run(uninterrupted, tmp_path, small_config):
    full_dir, full = uninterrupted
    out = tmp_path / "run"

    def crash_after_25(chunk_rows):
        if chunk_rows[-1]["iteration"] == 25:
            raise Crash

    with pytest.raises(Crash):
        train(small_config(SMALL), out, on_chunk=crash_after_25)
    assert run_dir.available(out) == [10, 20]
    assert len(rows(out)) == 25  # rows 21-25 were written after the last checkpoint
    resumed = train(small_config(SMALL), out, resume=True)
    assert rows(out) == rows(full_dir)
    for a, b in zip(
        jax.tree_util.tree_leaves(resumed.state.params), jax.tree_util.tree_leaves(full.state.params), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(jax.random.key_data(resumed.state.key), jax.random.key_data(full.state.key))


@UNINTERRUPTED_GROUP
def test_evaluation_rows_hold_means_and_confidence_half_widths(uninterrupted):
    full_dir, _ = uninterrupted
    evaluated = [r for r in rows(full_dir) if "eval_post_return" in r]
    assert [r["iteration"] for r in evaluated] == [10, 20, 30]
    for r in evaluated:
        assert r["eval_pre_return_ci95"] > 0 and r["eval_post_return_ci95"] > 0
        assert -25 < r["eval_post_return"] < 0


@UNINTERRUPTED_GROUP
def test_evaluation_half_widths_take_each_held_out_task_as_one_sample(uninterrupted, small_config):
    """Episodes of one task are correlated: the CI runs over the task means of [tasks, episodes]."""
    from scipy import stats

    from norml.evaluation import EVAL_SEED, heldout_key, heldout_program
    from norml.learner import MetaLearner
    from norml.training.programs import make_evaluator

    _, result = uninterrupted
    learner = MetaLearner.from_config(small_config(SMALL))
    row = make_evaluator(learner)(jax.tree_util.tree_map(lambda x: x[None], result.state))[0]
    # training's evaluation is the held-out evaluation under the one key rule
    key = heldout_key(EVAL_SEED, int(result.state.iteration))
    out = jax.device_get(heldout_program(learner, 3)(result.state.params, result.state.hyperparams, key))
    for name, returns in (("eval_pre_return", out["pre_returns"]), ("eval_post_return", out["post_returns"])):
        assert returns.shape == (3, 5)  # [eval_tasks, rollouts_per_task]
        task_means = np.asarray(returns, np.float64).mean(axis=1)
        assert row[name] == pytest.approx(task_means.mean(), rel=1e-5)
        assert row[name + "_ci95"] == pytest.approx(
            stats.t.ppf(0.975, 2) * task_means.std(ddof=1) / np.sqrt(3), rel=1e-4
        )


@UNINTERRUPTED_GROUP
def test_evaluation_does_not_change_training(uninterrupted, tmp_path, small_config):
    full_dir, _ = uninterrupted
    result = train(small_config(SMALL, eval_every=0), tmp_path / "run")

    def strip(rs):
        return [{k: v for k, v in r.items() if not k.startswith("eval_")} for r in rs]

    assert strip(rows(tmp_path / "run")) == strip(rows(full_dir))
    assert "eval_post_return" not in result.metrics[-1]


@UNINTERRUPTED_GROUP
def test_a_crash_while_saving_leaves_the_previous_checkpoint_current(
    uninterrupted, tmp_path, monkeypatch, small_config
):
    _, full = uninterrupted
    out = tmp_path / "run"
    config = small_config(SMALL)
    earlier = full.state._replace(iteration=full.state.iteration - 10)
    run_dir.write_checkpoint(out, int(earlier.iteration), checkpoint.encode_checkpoint(earlier, config))
    real_write = run_dir.write_file

    def dying_write(path, data):
        if path.name == "meta.json":
            real_write(path, data[: len(data) // 2])
            raise Crash  # killed halfway through the second file
        real_write(path, data)

    monkeypatch.setattr(run_dir, "write_file", dying_write)
    with pytest.raises(Crash):
        run_dir.write_checkpoint(out, int(full.state.iteration), checkpoint.encode_checkpoint(full.state, config))
    monkeypatch.setattr(run_dir, "write_file", real_write)
    assert run_dir.checkpoint_dir(out).name == "step_000020"
    assert run_dir.available(out) == [20]
    state, _ = checkpoint.load(run_dir.checkpoint_dir(out), config)
    assert int(state.iteration) == 20


@UNINTERRUPTED_GROUP
def test_tampered_incompatible_and_malicious_checkpoints_are_refused(uninterrupted, tmp_path):
    full_dir, _ = uninterrupted
    latest = run_dir.checkpoint_dir(full_dir)

    def copy():
        import shutil

        target = tmp_path / f"c{len(list(tmp_path.iterdir()))}"
        shutil.copytree(latest, target)
        return target

    flipped = copy()
    data = bytearray((flipped / "arrays.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (flipped / "arrays.npz").write_bytes(bytes(data))
    with pytest.raises(run_dir.CheckpointError, match="corrupted or was modified"):
        checkpoint.load(flipped)

    other_env = copy()
    meta = json.loads((other_env / "meta.json").read_text())
    with pytest.raises(run_dir.CheckpointError, match="is for algo 'norml', not 'maml'"):
        checkpoint.load(other_env, resolve_config("point-shaped", "maml"))
    meta["config"]["policy_hidden"] = [7]  # a different architecture: the arrays no longer fit
    (other_env / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(run_dir.CheckpointError, match="expected float32"):
        checkpoint.load(other_env)

    future = copy()
    meta = json.loads((future / "meta.json").read_text())
    meta["format_version"] = 99
    (future / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(run_dir.CheckpointError, match="format 99"):
        checkpoint.load(future)

    class Payload:
        def __reduce__(self):
            return (open, (str(tmp_path / "pwned"), "w"))

    evil = copy()
    blob = pickle.dumps(Payload())
    (evil / "arrays.npz").write_bytes(blob)
    meta = json.loads((evil / "meta.json").read_text())
    meta["arrays_sha256"] = __import__("hashlib").sha256(blob).hexdigest()  # even with a matching hash
    (evil / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(run_dir.CheckpointError, match="not a plain array archive"):
        checkpoint.load(evil)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.slow
def test_cli_resume_and_eval(tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "train",
        "--env",
        "point-shaped",
        "--algo",
        "maml",
        "--iterations",
        "12",
        "--num-tasks",
        "2",
        "--rollouts-per-task",
        "3",
        "--checkpoint-every",
        "5",
        "--eval-every",
        "0",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    full = rows(out)
    # pretend the process died after iteration 10: drop the last checkpoint and two metric rows
    import shutil

    shutil.rmtree(out / "checkpoints" / "step_000012")
    (out / "checkpoints" / "latest").write_text("step_000010")
    lines = (out / "metrics.jsonl").read_text().splitlines()
    (out / "metrics.jsonl").write_text("\n".join(lines[:11]) + "\n")
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    assert rows(out) == full
    capsys.readouterr()
    assert main(["eval", str(out), "--rollouts", "1,3", "--tasks", "4", "--json", str(tmp_path / "e.json")]) == 0
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "e.json").read_text())
    assert [r["adapt_rollouts"] for r in report["results"]] == [1, 3] and report["heldout_tasks"] == 4
    assert "post-adaptation" in printed
    assert "theta + offset" not in printed and "offset_return" not in report["results"][0]  # maml has no offset
    assert main(["eval", str(tmp_path / "nothing")]) == 2
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.count(f"run directory {str(tmp_path / 'nothing')!r} does not exist") == 2
    (tmp_path / "empty").mkdir()
    assert main(["train", "--resume", str(tmp_path / "empty")]) == 2
    assert "no checkpoint in" in capsys.readouterr().err


def test_confidence_interval_against_a_known_distribution():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, 10)
    mean, hw = mean_and_half_width(x)
    assert mean == pytest.approx(x.mean())
    assert hw == pytest.approx(2.2621571628 * x.std(ddof=1) / np.sqrt(10), rel=1e-8)  # t_{0.975, 9}
    covered = 0
    for _ in range(4000):
        sample = rng.normal(3.0, 2.0, 8)
        m, h = mean_and_half_width(sample)
        covered += abs(m - 3.0) <= h
    assert 0.935 <= covered / 4000 <= 0.965
    assert np.isnan(mean_and_half_width([1.0])[1])
