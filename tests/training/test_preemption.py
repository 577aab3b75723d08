"""Preemption and disk faults: SIGTERM/SIGINT checkpoint the iteration reached and resume exactly,
a full disk leaves the previous checkpoint current, and a run directory in use is locked."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
import uuid

import jax
import numpy as np
import pytest

from norml import run_dir
from norml.cli import main
from norml.errors import Preempted
from norml.run_dir import RunDirError
from norml.training import checkpoint, train
from norml.training.loggers import is_timing_key

# chunks end at 3, 6, 9, 10, 13, 16, 19, 20 (iterations_per_call 3, a checkpoint every 10)
SMALL = dict(iterations=20, num_tasks=2, rollouts_per_task=3, checkpoint_every=10, eval_every=0, iterations_per_call=3)


def _rows(path):
    return [
        {k: v for k, v in json.loads(line).items() if not is_timing_key(k)}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


def _untimed(metrics):
    return [{k: v for k, v in m.items() if not is_timing_key(k)} for m in metrics]


def _assert_same_params(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def _signal_after(iteration, *signums):
    """An on_chunk that sends this process `signums` once the chunk ending at `iteration` is in."""

    def on_chunk(chunk):
        rows = chunk[0] if isinstance(chunk[0], list) else chunk
        if rows[-1]["iteration"] == iteration:
            for signum in signums:
                os.kill(os.getpid(), signum)

    return on_chunk


@pytest.fixture
def sigint_handler():
    """sigint_handler(HANDLER): SIGINT's disposition for one test, the one before restored after.

    A shell without job control starts background jobs (`pytest ... &`) with SIGINT ignored,
    which training keeps ignored; the Ctrl-C tests install Python's own handler themselves.
    """
    before = signal.getsignal(signal.SIGINT)
    yield lambda handler: signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGINT, before)


# The tests of the module's reference (an uninterrupted training) run on one xdist worker (`--dist loadgroup`),
# so that the module fixture is built once.
REFERENCE_GROUP = pytest.mark.xdist_group("preemption-reference")


@pytest.fixture(scope="module")
def reference(small_config):
    return train(small_config(SMALL))


@pytest.mark.slow
@REFERENCE_GROUP
def test_sigterm_checkpoints_the_iteration_reached_and_resume_equals_an_uninterrupted_run(
    tmp_path, small_config, reference
):
    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Preempted) as caught:
        train(small_config(SMALL), out, on_chunk=_signal_after(6, signal.SIGTERM))
    assert (caught.value.signum, caught.value.iteration, caught.value.out_dir) == (signal.SIGTERM, 6, out)
    assert caught.value.exit_code == 143 and "SIGTERM" in str(caught.value) and f"--resume {out}" in str(caught.value)
    assert signal.getsignal(signal.SIGTERM) is before  # the handler was only there for the training
    assert run_dir.available(out) == [6]  # not a checkpoint_every boundary: the iteration reached
    assert int(checkpoint.load(run_dir.checkpoint_dir(out))[0].iteration) == 6
    assert [r["iteration"] for r in _rows(out)] == list(range(1, 7))
    resumed = train(small_config(SMALL), out, resume=True)
    assert _rows(out) == _untimed(reference.metrics)
    _assert_same_params(resumed.state.params, reference.state.params)


@pytest.mark.slow
def test_sigint_stops_every_seed_at_the_same_iteration_and_they_resume_together(tmp_path, small_config, sigint_handler):
    sigint_handler(signal.default_int_handler)
    config = small_config(SMALL, iterations=10)
    configs = [config.replace(seed=s) for s in (0, 1)]
    whole = train(configs, tmp_path / "whole")
    out = tmp_path / "run"
    with pytest.raises(Preempted) as caught:
        train(configs, out, on_chunk=_signal_after(3, signal.SIGINT))
    assert (caught.value.iteration, caught.value.out_dir, caught.value.exit_code) == (3, out, 130)
    for seed in (0, 1):
        assert run_dir.available(out / f"seed_{seed}") == [3]
    resumed = train(configs, out, resume=True)
    for seed, a, b in zip((0, 1), resumed, whole, strict=True):
        assert _rows(out / f"seed_{seed}") == _rows(tmp_path / "whole" / f"seed_{seed}")
        _assert_same_params(a.state.params, b.state.params)


def test_a_second_signal_aborts_without_the_stop_checkpoint(tmp_path, small_config, sigint_handler):
    out = tmp_path / "run"
    sigint_handler(signal.default_int_handler)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C's own handler is back after the first one
        train(small_config(SMALL), out, on_chunk=_signal_after(3, signal.SIGINT, signal.SIGINT))
    assert run_dir.available(out) == []
    assert signal.getsignal(signal.SIGINT) is before


def test_an_ignored_sigint_stays_ignored(tmp_path, small_config, sigint_handler):
    # as under `nohup norml train ... &`: Ctrl-C at the terminal must not reach the training
    sigint_handler(signal.SIG_IGN)
    result = train(small_config(SMALL, iterations=6), tmp_path / "run", on_chunk=_signal_after(3, signal.SIGINT))
    assert len(result.metrics) == 6 and run_dir.available(tmp_path / "run") == [6]
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


@pytest.mark.slow
def test_a_signal_in_the_last_chunk_ends_the_run_normally(tmp_path, small_config):
    result = train(small_config(SMALL, iterations=6), tmp_path / "run", on_chunk=_signal_after(6, signal.SIGTERM))
    assert len(result.metrics) == 6 and run_dir.available(tmp_path / "run") == [6]


# ----------------------------------------------------------------------------- the command line
CLI_ARGS = [
    "train",
    "--env",
    "point-shaped",
    "--algo",
    "maml-offset",
    "--num-tasks",
    "4",
    "--rollouts-per-task",
    "5",
    "--iterations-per-call",
    "5",
    "--eval-every",
    "0",
    "--quiet",
]


def _start(args):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen(
        [sys.executable, "-m", "norml", *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )


def _lines(path):
    try:
        return len(path.read_text().splitlines())
    except OSError:
        return 0


def _wait_for(proc, ready, limit=300):
    deadline = time.time() + limit
    while not ready():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.time() < deadline, "timed out"
        time.sleep(0.01)


@pytest.mark.slow
def test_cli_sigterm_exits_143_with_a_checkpoint_and_resume_is_exact(tmp_path, capsys):
    from norml.presets import resolve_config

    fields = dict(num_tasks=4, rollouts_per_task=5, iterations_per_call=5, eval_every=0, iterations=60)
    reference = train(resolve_config("point-shaped", "maml-offset", overrides={**fields, "checkpoint_every": 100}))
    out = tmp_path / "run"
    proc = _start([*CLI_ARGS, "--iterations", "60", "--checkpoint-every", "100", "--out", str(out)])
    _wait_for(proc, lambda: _lines(out / "metrics.jsonl") >= 12)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=300) == 143
    err = proc.stderr.read().decode()
    reached = _lines(out / "metrics.jsonl")
    assert 12 <= reached < 60 and reached % 5 == 0  # the chunk that was running finished
    assert f"SIGTERM: training stopped after iteration {reached}" in err and "--resume" in err
    assert run_dir.available(out) == [reached]
    assert main(["train", "--resume", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert _rows(out) == _untimed(reference.metrics)
    state, _ = checkpoint.load(run_dir.checkpoint_dir(out))
    _assert_same_params(state.params, reference.state.params)


# ----------------------------------------------------------------------------- the lock
@pytest.mark.slow
def test_a_locked_run_directory_is_refused_and_free_again_once_released(tmp_path, small_config):
    with run_dir.locked(tmp_path / "run"):
        with pytest.raises(RunDirError, match=r"'.*run' is in use by another training \(process \d+\)"):
            train(small_config(SMALL), tmp_path / "run", force=True)
        with pytest.raises(RunDirError, match="in use"), run_dir.locked(tmp_path / "run"):
            pass
        assert not (tmp_path / "run" / "config.json").exists()  # refused before anything was written
    train(small_config(SMALL, iterations=3), tmp_path / "run", force=True)


@pytest.mark.slow
def test_cli_refuses_a_second_training_on_a_directory_in_use_and_a_killed_one_does_not_block_resume(tmp_path, capsys):
    out = tmp_path / "run"
    proc = _start([*CLI_ARGS, "--iterations", "100000", "--checkpoint-every", "5", "--out", str(out)])
    try:
        _wait_for(proc, lambda: run_dir.has_checkpoint(out))
        for second in (
            [*CLI_ARGS, "--iterations", "10", "--out", str(out), "--force"],
            ["train", "--resume", str(out), "--quiet"],
        ):
            assert main(second) == 2
            err = capsys.readouterr().err
            assert f"run directory {str(out)!r} is in use by another training (process {proc.pid})" in err
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (out / ".lock").exists()  # left behind, but nobody holds it
    assert main(["train", "--resume", str(out), "--iterations", str(run_dir.reached(out) + 5), "--quiet"]) == 0
    capsys.readouterr()


# ----------------------------------------------------------------------------- a full disk
def _state_of_checkpoints(out):
    root = out / "checkpoints"
    return sorted(p.name for p in root.iterdir()), (root / "latest").read_text()


@REFERENCE_GROUP
def test_disk_full_while_writing_a_checkpoint_leaves_the_previous_one_current(
    tmp_path, small_config, monkeypatch, reference, capsys
):
    """Simulated: the files of the checkpoint at 20 fail with ENOSPC after half of their bytes."""
    out = tmp_path / "run"
    write = run_dir.write_file

    def full_disk(path, data):
        if "step_000020" not in str(path):
            return write(path, data)
        write(path, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(run_dir, "write_file", full_disk)
    with pytest.raises(RunDirError) as caught:
        train(small_config(SMALL), out)
    message = str(caught.value)
    assert "no space left on device" in message and str(out / "checkpoints") in message
    assert "iteration 20" in message and "the previous checkpoint (step_000010) stays current" in message
    assert _state_of_checkpoints(out) == (["latest", "step_000010"], "step_000010")  # nothing half-written
    assert main(["train", "--resume", str(out), "--quiet"]) == 2  # still full
    err = capsys.readouterr().err
    assert err.startswith("norml: error: cannot write the checkpoint") and "no space left on device" in err
    assert _state_of_checkpoints(out) == (["latest", "step_000010"], "step_000010")
    monkeypatch.undo()  # space again
    resumed = train(small_config(SMALL), out, resume=True)
    assert _rows(out) == _untimed(reference.metrics)
    _assert_same_params(resumed.state.params, reference.state.params)


def test_disk_full_while_moving_latest_keeps_it_and_drops_the_unpublished_checkpoint(
    tmp_path, small_config, monkeypatch
):
    import norml.fsutil

    out = tmp_path / "run"
    write = norml.fsutil.write_bytes_synced

    def full_for_latest(path, data):
        if path.name == "latest.tmp" and (out / "checkpoints" / "step_000020").exists():
            write(path, data[:3])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        write(path, data)

    monkeypatch.setattr(norml.fsutil, "write_bytes_synced", full_for_latest)
    with pytest.raises(RunDirError, match="no space left on device"):
        train(small_config(SMALL), out)
    assert _state_of_checkpoints(out) == (["latest", "step_000010"], "step_000010")
    assert run_dir.reached(out) == 10


def _mount_tmpfs(path, size):
    path.mkdir()
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs: {exc}")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")


def _free(path):
    stat = os.statvfs(path)
    return stat.f_bavail * stat.f_frsize


@REFERENCE_GROUP
def test_disk_full_on_a_real_tmpfs(tmp_path, small_config, capsys, reference):
    """A 2 MiB tmpfs, filled after the checkpoint at 10 until 48 KiB are left: room for the
    metrics rows, none for the checkpoint at 20 (~130 KB)."""
    disk = tmp_path / f"tmpfs-{uuid.uuid4().hex[:8]}"
    _mount_tmpfs(disk, "2m")
    try:
        out = disk / "run"
        states = []

        def fill(rows):
            if rows[-1]["iteration"] == 10:
                states.append(_state_of_checkpoints(out))
                with open(disk / "filler", "wb") as filler:
                    filler.write(b"\0" * (_free(disk) - 48 * 1024))

        with pytest.raises(RunDirError) as caught:
            train(small_config(SMALL), out, on_chunk=fill)
        assert f"in {str(out / 'checkpoints')!r}: no space left on device" in str(caught.value)
        assert _state_of_checkpoints(out) == states[0] == (["latest", "step_000010"], "step_000010")
        assert not [p for p in (out / "checkpoints").iterdir() if p.name.startswith(".")]  # nothing half-written
        assert [r["iteration"] for r in _rows(out)] == list(range(1, 21))  # the rows fitted; resume redoes them
        args = ["train", "--resume", str(out), "--quiet"]
        assert main(args) == 2  # still full
        assert "no space left on device" in capsys.readouterr().err
        assert _state_of_checkpoints(out) == states[0]
        (disk / "filler").unlink()
        assert main(args) == 0
        capsys.readouterr()
        assert _rows(out) == _untimed(reference.metrics)
    finally:
        subprocess.run(["umount", str(disk)], check=False)
