"""The persistent compilation cache of the `norml` command: on by default, off by the switch."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from norml.compilation_cache import cache_dir


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("NORML_CACHE_DIR", raising=False)
    monkeypatch.setenv("NORML_COMPILATION_CACHE", "on")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "norml" / "jax"
    monkeypatch.setenv("NORML_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    for off in ("off", "0", "False", "no"):
        monkeypatch.setenv("NORML_COMPILATION_CACHE", off)
        assert cache_dir() is None


def _train(tmp_path, out, **env):
    environment = {**os.environ, "JAX_PLATFORMS": "cpu", **env}
    command = [
        sys.executable,
        "-m",
        "norml.cli",
        "train",
        "--env",
        "point-shaped",
        "--algo",
        "norml",
        "--iterations",
        "2",
        "--num-tasks",
        "2",
        "--rollouts-per-task",
        "2",
        "--eval-every",
        "0",
        "--tensorboard",
        "false",
        "--out",
        str(tmp_path / out),
        "--quiet",
    ]
    subprocess.run(command, check=True, env=environment, cwd=tmp_path, capture_output=True, timeout=600)


@pytest.mark.slow
def test_the_command_fills_the_cache_and_a_second_run_adds_nothing_new(tmp_path):
    cache = tmp_path / "cache"
    _train(tmp_path, "a", NORML_COMPILATION_CACHE="on", NORML_CACHE_DIR=str(cache))
    first = sorted(p.name for p in cache.iterdir())
    assert any(name.startswith("jit_run") for name in first), first  # the training chunk program
    _train(tmp_path, "b", NORML_COMPILATION_CACHE="on", NORML_CACHE_DIR=str(cache))
    assert sorted(p.name for p in cache.iterdir()) == first  # every program came from the cache
    _train(tmp_path, "c", NORML_COMPILATION_CACHE="off", NORML_CACHE_DIR=str(tmp_path / "unused"))
    assert not Path(tmp_path / "unused").exists()
