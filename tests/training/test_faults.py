"""Faults: a NaN stops training cleanly, keeps the last good checkpoint, and resume goes on."""

import json
import os
import random
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.errors import NonFiniteError
from norml.learner import Hyperparams, MetaLearner
from norml.learner.meta_learner import call_phase
from norml.presets import resolve_config
from norml.training import checkpoint, programs, train


def poison(iteration: int):
    """MetaLearner.iteration with the outer loss and the parameters' finiteness turned NaN in `iteration`."""
    real = MetaLearner.iteration

    def poisoned(self, state, run=call_phase):
        new_state, metrics = real(self, state, run)
        hit = state.iteration + 1 == iteration
        metrics = {**metrics, "outer_loss": jnp.where(hit, jnp.nan, metrics["outer_loss"])}
        metrics["parameters_finite"] = metrics["parameters_finite"] & ~hit
        return new_state, metrics

    return poisoned


@pytest.fixture
def poison_at_iteration_13(monkeypatch, fresh_programs):
    """The outer loss and the parameters turn NaN in iteration 13 (as a diverging run would); the
    programs are compiled afresh, so that the poisoned iteration is the one traced."""
    monkeypatch.setattr(MetaLearner, "iteration", poison(13))


SMALL = dict(iterations=20, num_tasks=2, rollouts_per_task=3, checkpoint_every=5, eval_every=0, iterations_per_call=4)


def test_a_patch_of_traced_code_needs_fresh_programs(monkeypatch, fresh_programs, small_config):
    """Why the poisoning tests take fresh_programs: a program compiled before a patch is kept per
    learner structure and goes on running the unpatched code (shown on the initial-state program,
    the cheapest of those kept; the chunk and evaluation programs are kept alike)."""
    config = small_config(num_tasks=2, rollouts_per_task=2)
    learner, hyper = MetaLearner.from_config(config), Hyperparams.from_config(config)
    assert programs.init_states(learner, hyper, [0]).iteration.tolist() == [0]
    real = MetaLearner.init
    monkeypatch.setattr(
        MetaLearner, "init", lambda self, key, hyper: real(self, key, hyper)._replace(iteration=jnp.int32(7))
    )
    assert programs.init_states(learner, hyper, [0]).iteration.tolist() == [0]  # the kept program
    programs.clear_programs()
    assert programs.init_states(learner, hyper, [0]).iteration.tolist() == [7]


@pytest.mark.slow
def test_nan_stops_training_naming_iteration_and_quantity(tmp_path, poison_at_iteration_13, small_config):
    out = tmp_path / "run"
    with pytest.raises(
        NonFiniteError, match=r"non-finite value in the outer loss at iteration 13: .*last good checkpoint is step 10"
    ):
        train(small_config(SMALL), out)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(1, 13))  # the good iterations only
    assert run_dir.available(out) == [5, 10]
    state, _ = checkpoint.load(run_dir.checkpoint_dir(out))
    assert int(state.iteration) == 10


@pytest.mark.slow
def test_cli_reports_divergence_and_resumes_with_a_lower_learning_rate(
    tmp_path, capsys, monkeypatch, poison_at_iteration_13
):
    out = tmp_path / "run"
    args = [
        "train",
        "--env",
        "point-shaped",
        "--algo",
        "norml",
        "--iterations",
        "20",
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
    assert main(args) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite value in the outer loss at iteration 13" in err[0] and "--resume" in err[0]
    monkeypatch.undo()  # the fault is gone, and so are the programs compiled with it
    programs.clear_programs()
    assert main(["train", "--resume", str(out), "--outer-lr", "1e-4", "--quiet"]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(1, 21))
    assert json.loads((out / "config.json").read_text())["config"]["outer_lr"] == 1e-4


# ----------------------------------------------------------------------------- kill -9 at any moment

KILL_ARGS = [
    "train",
    "--env",
    "point-shaped",
    "--algo",
    "maml-offset",
    "--iterations",
    "120",
    "--num-tasks",
    "4",
    "--rollouts-per-task",
    "5",
    "--checkpoint-every",
    "10",
    "--iterations-per-call",
    "5",
    "--eval-every",
    "40",
    "--eval-tasks",
    "3",
    "--quiet",
]
# the child: optionally slow down checkpoint writes so that a kill can land inside one
CHILD = """
import sys, time
import norml.run_dir
if sys.argv[1] == "slow-save":
    write = norml.run_dir.write_file
    def slow(path, data):
        write(path, data)
        time.sleep(0.5)
    norml.run_dir.write_file = slow
from norml.cli import main
raise SystemExit(main(sys.argv[2:]))
"""


def _lines(path):
    try:
        return len(path.read_text().splitlines())
    except OSError:
        return 0


def _run_until(out, args, mode, kill_when):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, mode, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.time() + 240
    while proc.poll() is None and time.time() < deadline:
        if kill_when():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.005)
    assert proc.wait(timeout=240) == 0, proc.stderr.read().decode()
    return False


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_equals_an_uninterrupted_run(tmp_path):
    reference = train(
        resolve_config(
            "point-shaped",
            "maml-offset",
            overrides=dict(
                iterations=120,
                num_tasks=4,
                rollouts_per_task=5,
                checkpoint_every=10,
                iterations_per_call=5,
                eval_every=40,
                eval_tasks=3,
            ),
        )
    )
    out = tmp_path / "run"
    metrics = out / "metrics.jsonl"
    rng = random.Random(0)
    kills = 0
    first = True
    while True:
        args = (KILL_ARGS + ["--out", str(out)]) if first else ["train", "--resume", str(out), "--quiet"]
        done = _lines(metrics) if not first else 0
        if kills == 2:  # inside a checkpoint write: the temporary directory exists
            killed = _run_until(out, args, "slow-save", lambda: any((out / "checkpoints").glob(".tmp-*")))
        elif kills < 4:
            target = rng.randint(done + 1, min(done + 30, 115))  # short of 120: every kill lands
            killed = _run_until(out, args, "plain", lambda target=target: _lines(metrics) >= target)
        else:
            killed = _run_until(out, args, "plain", lambda: False)
        first = False
        if not killed:
            break
        kills += 1
        assert run_dir.checkpoint_dir(out).is_dir()  # a current, complete checkpoint after every kill
    assert kills == 4
    from norml.training.loggers import is_timing_key

    rows = [
        {k: v for k, v in json.loads(line).items() if not is_timing_key(k)} for line in metrics.read_text().splitlines()
    ]
    assert rows == [{k: v for k, v in m.items() if not is_timing_key(k)} for m in reference.metrics]
    state, _ = checkpoint.load(run_dir.checkpoint_dir(out))
    for a, b in zip(
        jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(reference.state.params), strict=True
    ):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- long-run health
def _rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


@pytest.mark.slow
def test_long_run_has_flat_memory_and_compiles_only_at_the_start(fresh_programs):
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: compiles.append(event) if "backend_compile" in event else None
    )
    samples = []
    after_first = []

    def on_chunk(rows):
        samples.append((rows[-1]["iteration"], _rss_mb()))
        if len(samples) == 1:
            after_first.append(len(compiles))

    result = train(
        resolve_config(  # a leak grows with the chunks, not with the batch: small batches, many chunks
            "point-shaped",
            "norml",
            overrides={"iterations": 1000, "eval_every": 0, "num_tasks": 4, "rollouts_per_task": 5},
        ),
        on_chunk=on_chunk,
    )
    assert len(result.metrics) == 1000
    assert len(compiles) == after_first[0], "recompiled after the first chunk"
    early = np.mean([rss for it, rss in samples if 100 <= it <= 200])
    late = np.mean([rss for it, rss in samples if it >= 900])
    print(
        f"RSS {early:.1f} MB at iterations 100-200, {late:.1f} MB at 900-1000; "
        f"{after_first[0]} compilations, all in the first chunk"
    )
    assert late - early < 20.0
