"""The examples/ scripts run as a newcomer would run them: `python -m examples.NAME --quick`.

Each runs from the repo root, on the CPU: the examples in this interpreter, as `python -m` runs
them (`runpy`, `__main__`, their exit status), so that they share the session's compiled
programs; the `norml` command that trains the example env by module name in a fresh process,
where only the `--env examples.custom_env:glider-flipped` import can register the env.
"""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = "examples.custom_env:glider-flipped"


def run(*args: str, timeout: float = 900) -> str:
    """Run `python ARGS...` from the repo root; assert it succeeds; return its stdout."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{args} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture
def run_example(monkeypatch, capsys):
    """run_example(NAME, *ARGS): `python -m examples.NAME ARGS...` from the repo root, in this
    interpreter; asserts it exits 0 and returns its stdout."""

    def run_module(name: str, *args: str) -> str:
        monkeypatch.chdir(ROOT)
        monkeypatch.syspath_prepend(str(ROOT))  # examples/ is not installed: import it from the repo root
        monkeypatch.setattr(sys, "argv", [f"examples/{name}.py", *args])
        with pytest.raises(SystemExit) as exited:
            runpy.run_module(f"examples.{name}", run_name="__main__", alter_sys=True)
        out, err = capsys.readouterr()
        assert exited.value.code == 0, f"{name} {args} exited {exited.value.code}\n{out}\n{err}"
        return out

    return run_module


def test_custom_env_registration_carries_the_tuned_defaults(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))  # examples/ is not installed: import it from the repo root
    import examples.custom_env  # noqa: F401
    from norml.presets import resolve_config

    config = resolve_config(ENV, "norml")
    assert (config.inner_lr_init, config.outer_lr, config.log_std_init) == (1.0, 3e-3, -0.5)
    assert (config.iterations, config.num_tasks, config.rollouts_per_task) == (300, 8, 10)
    assert resolve_config(ENV, "dr").inner_lr_init == 0.0  # dr's own rule still wins over the env's defaults


@pytest.mark.slow
def test_cli_trains_the_custom_env_by_module_name(tmp_path):
    out = tmp_path / "run"
    run("-m", "norml.cli", "train", "--env", ENV, "--algo", "norml", "--iterations", "3", "--out", str(out), "--quiet")
    config = json.loads((out / "config.json").read_text())["config"]
    assert config["env"] == ENV and config["iterations"] == 3 and config["inner_lr_init"] == 1.0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3] and "eval_post_return" in rows[-1]


@pytest.mark.slow
def test_train_custom_env_example(run_example, tmp_path):
    stdout = run_example("train_custom_env", "--quick", "--out", str(tmp_path / "run"))
    assert "iteration    3: held-out return before adaptation" in stdout
    assert (tmp_path / "run" / "checkpoints" / "latest").exists()


def test_adapt_from_log_example(run_example, tmp_path):
    stdout = run_example("adapt_from_log", "--quick", "--out", str(tmp_path))
    assert stdout.count("transitions; return") == 4 and "adapted from the log" in stdout
    log = np.load(tmp_path / "log-0.npz")
    assert sorted(log.files) == ["actions", "next_observations", "observations"]  # no rewards in the log
    assert log["observations"].shape == (10, 20, 2) and log["actions"].shape == (10, 20, 2)
    assert (tmp_path / "adapted-3" / "policy.json").is_file()


def test_sweep_example(run_example, tmp_path):
    pytest.importorskip("optuna")
    stdout = run_example("sweep", "--quick", "--out", str(tmp_path))
    assert "2 complete trials; best: inner_lr_init" in stdout
    best = json.loads((tmp_path / "best_config.json").read_text())
    assert best["env"] == ENV and best["iterations"] == 3 and best["log_std_init"] == -0.5
    assert 0.3 <= best["inner_lr_init"] <= 3 and 1e-3 <= best["outer_lr"] <= 1e-2
