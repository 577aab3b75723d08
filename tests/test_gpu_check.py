"""benchmarks/gpu_check.py: its --dry run reports every stage ok on the CPU, and a budget too small
for the later stages skips them with the report still written (also through gpu_check.sh)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["device", "agreement", "throughput", "meta_iteration", "seeds"]


@pytest.fixture(scope="module")
def gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


def numbers(tree, path=""):
    """(path, value) of every int and float (not bool) in a JSON tree."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from numbers(value, f"{path}/{key}")
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from numbers(value, f"{path}/{i}")
    elif isinstance(tree, int | float) and not isinstance(tree, bool):
        yield path, tree


def stages(report) -> dict[str, dict]:
    return {stage["name"]: stage for stage in report["stages"]}


def check_every_stage_ok(report, out: Path) -> None:
    assert [stage["name"] for stage in report["stages"]] == STAGES
    assert {name: stage["status"] for name, stage in stages(report).items()} == dict.fromkeys(STAGES, "ok")
    assert report["dry"] is True and report["complete"] is True and report["budget_s"] == 3600
    assert report["started_at"] <= report["finished_at"] and report["machine"]["cpu_count"] >= 1
    assert not list(out.parent.glob("*.tmp"))  # the atomic writes left no temporary file
    for stage in report["stages"]:
        assert stage["seconds"] > 0 and stage["budget_s"] > 0
        for key, item in stage["results"].items():
            if isinstance(item, dict) and "status" in item:
                assert item["status"] == "ok", (stage["name"], key, item)
    device = stages(report)["device"]["results"]
    assert device["backend"] == "cpu" and device["versions"]["mujoco-mjx"] != "not installed"


def check_mjx_agrees_with_mujoco_batch(report) -> None:
    results = stages(report)["agreement"]["results"]
    assert set(results) == set(report["sizes"]["robots"]) == {"halfcheetah"}
    for robot, result in results.items():
        assert result["passed"] is True, result
        assert result["initial_state_max_abs_diff"] == 0.0  # both backends start from the same states
        assert len(result["qpos_max_abs_diff_per_step"]) == result["steps"] > 0
        for path, value in numbers(result):
            assert math.isfinite(value) and value >= 0, (robot, path, value)
        assert max(result["qpos_max_abs_diff"], result["qvel_max_abs_diff"]) <= result["tolerance"]


def check_timings_positive_and_finite(report) -> None:
    by_name = stages(report)
    assert set(by_name["throughput"]["results"]) == {"halfcheetah/mjx", "halfcheetah/mujoco-batch"}
    assert set(by_name["meta_iteration"]["results"]) == {"halfcheetah-motor", "point-shaped", "cartpole-sensor"}
    assert by_name["seeds"]["results"]["halfcheetah-motor"]["seeds"] == 5
    for name in ("throughput", "meta_iteration", "seeds"):
        values = list(numbers(by_name[name]["results"]))
        assert values
        for path, value in values:
            assert math.isfinite(value) and value > 0, (name, path, value)
    for result in by_name["meta_iteration"]["results"].values():
        assert {"compile_s", "first_call_s", "s_per_iteration", "env_steps_per_s"} <= set(result)


# One test for the whole dry run, so that pytest-xdist runs it once (most of it compiling one MJX
# and five training programs).
@pytest.mark.slow
def test_dry_run_reports_every_stage_ok(gpu_check, tmp_path):
    out = tmp_path / "dry.json"
    # a generous budget: on a loaded machine (CI's workers) a stage's share must not run out
    assert gpu_check.main(["--dry", "--budget", "3600", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    check_every_stage_ok(report, out)
    check_mjx_agrees_with_mujoco_batch(report)
    check_timings_positive_and_finite(report)


def test_the_gpu_sizes_keep_both_robots_that_the_dry_run_cuts_to_one(gpu_check):
    assert gpu_check.GPU_SIZES.robots == ("halfcheetah", "hopper") == tuple(gpu_check.ROBOT_FAMILIES)
    assert gpu_check.DRY_SIZES.robots == ("halfcheetah",)


def test_a_budget_too_small_skips_the_later_stages_and_still_reports(gpu_check, tmp_path, monkeypatch):
    snapshots = []
    write = gpu_check.Check.write

    def recording_write(check):
        write(check)
        snapshots.append([stage["status"] for stage in json.loads(Path(check.args.out).read_text())["stages"]])

    monkeypatch.setattr(gpu_check.Check, "write", recording_write)
    out = tmp_path / "tiny.json"
    assert gpu_check.main(["--dry", "--budget", "0", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["budget_s"] == 0 and report["complete"] is True
    assert [stage["status"] for stage in report["stages"]] == ["ok"] + ["skipped"] * 4
    assert all("minimum" in stage["note"] for stage in report["stages"][1:])
    assert snapshots[0] == ["pending"] * 5  # written before any stage ran
    assert ["ok"] + ["pending"] * 4 in snapshots  # and again after the device stage


def test_a_failing_stage_is_reported_with_its_error(gpu_check, tmp_path, monkeypatch):
    def broken_device_facts():
        raise RuntimeError("no devices today")

    monkeypatch.setattr(gpu_check, "device_facts", broken_device_facts)
    out = tmp_path / "failed.json"
    assert gpu_check.main(["--dry", "--budget", "0", "--out", str(out)]) == 1
    device = json.loads(out.read_text())["stages"][0]
    assert device["status"] == "failed" and device["error"] == "RuntimeError: no devices today"
    assert "broken_device_facts" in device["traceback"]


def test_the_shell_script_runs_the_check_in_an_existing_venv(tmp_path):
    out = tmp_path / "sh.json"
    environment = {**os.environ, "GPU_CHECK_VENV": sys.prefix, "JAX_PLATFORMS": "cpu"}
    # a cold JAX start takes over 10 s on 2 busy cores: more than the default 15 s past --budget 0
    environment["GPU_CHECK_GRACE_S"] = "100"
    command = [str(ROOT / "benchmarks" / "gpu_check.sh"), "--skip-install", "--dry", "--budget", "0", "--out", str(out)]
    done = subprocess.run(command, env=environment, capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    assert report["budget_s"] == 0 and stages(report)["device"]["status"] == "ok"
    assert "--skip-install" not in report["machine"]["argv"]
