"""Multi-process training through jax.distributed: 2 processes on localhost (CPU, gloo).

Each process is a `norml train` with --coordinator/--num-processes/--process-id and one CPU
device, so the task axis (or, with two seeds, the seed axis) spans the two processes. In
float64 the 2-process run must equal the 1-process run to 1e-9: that checks the math. The
float32 agreement to rounding is test_sharding.py's (the same sharded program over two devices
of one process), and the kill test below trains in float32 over two processes. Only process 0
writes. On this 2-core machine the collectives do not deadlock with jax 0.10.2's shard_map (no
XLA setting needed).
A killed process makes the other one stop within a bounded time: exit 4 with an error that
names the last checkpoint when its collective fails first, or JAX's abort ("another task
died") when the coordination service notices first; `--resume` on both processes then
finishes the run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

SMALL = [
    *("--env", "point-shaped", "--algo", "norml", "--num-tasks", "4", "--rollouts-per-task", "2"),
    *("--horizon", "20", "--iterations-per-call", "2", "--checkpoint-every", "2", "--quiet"),
    *("--eval-every", "4", "--eval-tasks", "4", "--lr-schedule", "constant"),
]


# SMALL's constant schedule: the resumes below train on with another --iterations, which a linear
# schedule would stretch, and compare against a run of that length from the start.
# The float64 tests train SMALL's structure: one xdist worker runs them one after another
# (`--dist loadgroup`), so that the first compiles the 1- and 2-process programs into the
# session's cache and the others load them.
FLOAT64_GROUP = pytest.mark.xdist_group("distributed-float64")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def environment(x64: bool) -> dict:
    # the test session's compilation cache, as `norml train` uses its own: in a multi-process run
    # JAX lets process 0 alone write it, and a resume or a later run loads what an earlier compiled
    env = dict(os.environ)  # the session's XLA_FLAGS (its optimization level) included
    if x64:
        env["JAX_ENABLE_X64"] = "1"
    else:
        env.pop("JAX_ENABLE_X64", None)
    return env


def norml(args: list[str], **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "norml.cli", "train", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def processes(args: list[str], x64: bool, count: int = 2, heartbeat: int = 60) -> list[subprocess.Popen]:
    address = f"localhost:{free_port()}"
    flags = ["--coordinator", address, "--num-processes", str(count), "--heartbeat-timeout", str(heartbeat)]
    env = environment(x64)
    return [norml([*args, *flags, "--process-id", str(i)], env=env) for i in range(count)]


def finish(procs: list[subprocess.Popen], timeout: float = 600) -> list[tuple[int, str]]:
    out = []
    for p in procs:
        _, err = p.communicate(timeout=timeout)
        out.append((p.returncode, err))
    return out


def rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def assert_rows_close(a: list[dict], b: list[dict], rel: float) -> None:
    assert [r["iteration"] for r in a] == [r["iteration"] for r in b]
    for x, y in zip(a, b, strict=True):
        for key in ("pre_return", "post_return", "grad_norm", "outer_loss", "env_steps", "eval_post_return"):
            if key in x:
                assert math.isclose(x[key], y[key], rel_tol=rel, abs_tol=rel), (key, x["iteration"], x[key], y[key])


@pytest.mark.slow
@FLOAT64_GROUP
@pytest.mark.parametrize("seeds", [None, "0-1"], ids=["tasks-over-processes", "seeds-over-processes"])
def test_two_processes_equal_one_in_float64(tmp_path, seeds):
    args = [*SMALL, "--iterations", "4"] + (["--seeds", seeds] if seeds else [])
    one = norml([*args, "--out", str(tmp_path / "one")], env=environment(x64=True))
    ((code, err),) = finish([one])
    assert code == 0, err[-2000:]
    results = finish(processes([*args, "--out", str(tmp_path / "two")], x64=True))
    assert [code for code, _ in results] == [0, 0], results[0][1][-2000:] + results[1][1][-2000:]
    runs = [Path("seed_0"), Path("seed_1")] if seeds else [Path(".")]
    for run in runs:
        assert_rows_close(rows(tmp_path / "one" / run), rows(tmp_path / "two" / run), rel=1e-9)
        assert len(rows(tmp_path / "two" / run)) == 4  # written once: by process 0 alone


def wait_for_checkpoint(run: Path, iteration: int, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        latest = run / "checkpoints" / "latest"
        if latest.exists() and int(latest.read_text().strip().split("_")[-1]) >= iteration:
            return
        time.sleep(0.2)
    raise AssertionError(f"no checkpoint of iteration {iteration} in {run} after {timeout} s")


@pytest.mark.slow
def test_a_killed_process_stops_the_other_and_the_run_resumes(tmp_path):
    run = tmp_path / "run"
    args = [*SMALL, "--iterations", "400", "--keep-checkpoints", "0", "--out", str(run)]
    first, second = processes(args, x64=False, heartbeat=10)
    wait_for_checkpoint(run, 4)
    second.send_signal(signal.SIGKILL)
    killed_at = time.monotonic()
    _, err = first.communicate(timeout=120)
    second.communicate()
    assert time.monotonic() - killed_at < 60  # bounded: no hang in the collective
    reached = int((run / "checkpoints" / "latest").read_text().strip().split("_")[-1])
    # whichever notices first: norml's failed collective (exit 4), or JAX's coordination service (abort)
    if first.returncode == 4:
        assert "another process of the run has died or become unreachable" in err
        assert f"the last checkpoint is step {reached}" in err and f"--resume {run}" in err
    else:
        assert first.returncode == -signal.SIGABRT, err[-2000:]
        assert "This most likely indicates that another task died" in err

    end = reached + 6
    results = finish(processes(["--resume", str(run), "--iterations", str(end), "--quiet"], x64=False))
    assert [code for code, _ in results] == [0, 0], results[0][1][-2000:]
    assert [r["iteration"] for r in rows(run)] == list(range(1, end + 1))  # each iteration once


@pytest.mark.slow
@FLOAT64_GROUP
def test_sigterm_to_one_process_checkpoints_both_and_the_resume_is_exact(tmp_path):
    """SLURM may signal one task first: every process stops after the same chunk (exit 143)."""
    args = [*SMALL, "--iterations", "400", "--keep-checkpoints", "0"]
    first, second = processes([*args, "--out", str(tmp_path / "run")], x64=True)
    wait_for_checkpoint(tmp_path / "run", 4)
    second.send_signal(signal.SIGTERM)
    results = finish([first, second], timeout=300)
    assert [code for code, _ in results] == [143, 143], results[0][1][-2000:]
    reached = int((tmp_path / "run" / "checkpoints" / "latest").read_text().strip().split("_")[-1])
    assert reached < 400 and f"after iteration {reached}" in results[0][1]
    end = reached + 4
    results = finish(processes(["--resume", str(tmp_path / "run"), "--iterations", str(end), "--quiet"], x64=True))
    assert [code for code, _ in results] == [0, 0], results[0][1][-2000:]
    # the uninterrupted reference, on one process
    ((code, err),) = finish(
        [norml([*SMALL, "--iterations", str(end), "--out", str(tmp_path / "ref")], env=environment(x64=True))]
    )
    assert code == 0, err[-2000:]
    assert_rows_close(rows(tmp_path / "ref"), rows(tmp_path / "run"), rel=1e-9)
