"""Sharding over devices (norml.parallel): the same training on 1 device and on 2.

Two XLA host devices stand in for two accelerators (tests/sharding_check.py runs in a fresh
interpreter with XLA_FLAGS=--xla_force_host_platform_device_count=2). In float64 the sharded
run must equal the one-device run to 1e-9: that checks the math (task slices, their keys, the
pmean of the meta-gradient, the masked minibatches, the seed axis). In float32 the two differ
by rounding, amplified through the second-order meta-gradient (about 1e-3 relative in the
gradient norm): they must agree to that, and a wrong reduction (a sum for a mean) would not.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

CHECK = Path(__file__).with_name("sharding_check.py")


def run_check(cases: list[str], x64: bool) -> dict:
    # the session's flags (its optimization level) and two host devices
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"}
    if x64:
        env["JAX_ENABLE_X64"] = "1"
    else:
        env.pop("JAX_ENABLE_X64", None)
    done = subprocess.run(
        [sys.executable, str(CHECK), *cases], capture_output=True, text=True, env=env, timeout=900, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


# The tests of one float64 subprocess (six trainings, most of it compiling): one xdist worker
# runs them all (`--dist loadgroup`), so the module fixture runs once.
FLOAT64_GROUP = pytest.mark.xdist_group("sharding-float64")


@pytest.fixture(scope="module")
def float64_runs():
    return run_check(["point", "minibatches", "seeds"], x64=True)


def assert_rows_close(rows_1: list[list[dict]], rows_2: list[list[dict]], rel: float) -> None:
    assert len(rows_1) == len(rows_2)
    for seed_1, seed_2 in zip(rows_1, rows_2, strict=True):
        assert [r["iteration"] for r in seed_1] == [r["iteration"] for r in seed_2]
        for a, b in zip(seed_1, seed_2, strict=True):
            for key in ("pre_return", "post_return", "outer_loss", "grad_norm", "env_steps", "eval_post_return"):
                if key in a:
                    assert math.isclose(a[key], b[key], rel_tol=rel, abs_tol=rel), (key, a["iteration"], a[key], b[key])


@pytest.mark.slow
@FLOAT64_GROUP
@pytest.mark.parametrize("case", ["point", "minibatches", "seeds"])
def test_float64_sharded_training_equals_one_device(float64_runs, case):
    run = float64_runs[case]
    assert run["device_count"] == 2
    assert_rows_close(run["devices_1"], run["devices_2"], rel=1e-9)
    assert run["param_diff"] < 1e-9


@pytest.mark.slow
@FLOAT64_GROUP
def test_seed_axis_trains_each_seed_as_alone(float64_runs):
    """Two seeds over two devices: one seed per device, and the seeds still differ."""
    rows = float64_runs["seeds"]["devices_2"]
    assert rows[0][0]["pre_return"] != rows[1][0]["pre_return"]


@pytest.mark.slow
def test_float32_sharded_training_agrees_to_rounding():
    run = run_check(["point"], x64=False)["point"]
    one, two = run["devices_1"][0], run["devices_2"][0]
    # iteration 1 samples with the same parameters and keys: only summation order differs
    assert math.isclose(one[0]["pre_return"], two[0]["pre_return"], rel_tol=1e-5)
    assert math.isclose(one[0]["post_return"], two[0]["post_return"], rel_tol=1e-5)
    assert math.isclose(one[0]["grad_norm"], two[0]["grad_norm"], rel_tol=1e-2)
    assert run["param_diff"] < 0.05


@pytest.mark.slow
def test_float64_sharded_cheetah_equals_one_device():
    """mujoco-batch's pure_callback runs once per device, on that device's tasks."""
    run = run_check(["cheetah"], x64=True)["cheetah"]
    assert_rows_close(run["devices_1"], run["devices_2"], rel=1e-8)
    assert run["param_diff"] < 1e-8


class _FakeDevice:
    def __init__(self, i):
        self.id = i


def test_task_count_that_does_not_divide_is_refused(monkeypatch):
    from norml import parallel
    from norml.errors import ShardingError

    monkeypatch.setattr(parallel.jax, "devices", lambda: [_FakeDevice(0), _FakeDevice(1)])
    with pytest.raises(ShardingError, match=r"num_tasks=3 does not divide over the 2 devices of the task axis"):
        parallel.make_mesh(num_seeds=1, num_tasks=3)
    with pytest.raises(ShardingError, match=r"eval_tasks=5 does not divide"):
        parallel.make_mesh(num_seeds=1, num_tasks=4, eval_tasks=5)
    # two seeds take both devices: the task axis has one, so any task count works
    monkeypatch.setattr(parallel, "Mesh", lambda grid, names: (grid.shape, names))
    assert parallel.make_mesh(num_seeds=2, num_tasks=3) == ((2, 1), (parallel.SEEDS, parallel.TASKS))
    assert parallel.make_mesh(num_seeds=3, num_tasks=4) == ((1, 2), (parallel.SEEDS, parallel.TASKS))
    assert parallel.make_mesh(num_seeds=1, num_tasks=3, devices=1) is None


def test_more_devices_than_exist_is_a_clear_cli_error(tmp_path, capsys):
    from norml.cli import main

    code = main(["train", "--env", "point-shaped", "--algo", "norml", "--devices", "5", "--out", str(tmp_path / "r")])
    assert code == 2
    assert "--devices must be in 1..1 (the devices JAX sees), got 5" in capsys.readouterr().err
    assert not (tmp_path / "r" / "metrics.jsonl").exists()


def test_incomplete_multi_process_flags_are_refused(capsys):
    from norml.cli import main

    code = main(["train", "--env", "point-shaped", "--algo", "norml", "--coordinator", "localhost:1234"])
    assert code == 2
    assert "needs all three of --coordinator HOST:PORT, --num-processes N and --process-id I" in capsys.readouterr().err
