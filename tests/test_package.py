"""The package around the code: its public API, a light import, one version, shipped type hints."""

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import pytest

import norml


def test_public_api_imports_from_the_package():
    import norml.api
    import norml.deploy
    import norml.training
    from norml import AdaptedPolicy, Agent, DeployError, TrainResult, envs, load, train

    assert (load, Agent, AdaptedPolicy, DeployError) == (
        norml.deploy.load,
        norml.deploy.Agent,
        norml.deploy.AdaptedPolicy,
        norml.deploy.DeployError,
    )
    assert (train, TrainResult) == (norml.api.train, norml.training.TrainResult)
    assert envs.make("point-shaped").horizon > 0
    assert set(norml.__all__) <= set(dir(norml))
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        norml.nonexistent  # noqa: B018 (the attribute access is the test)


def test_importing_norml_does_not_import_jax_until_the_api_is_used():
    code = (
        "import sys, norml\n"
        "print(sorted(m for m in ('jax', 'optax', 'mujoco') if m in sys.modules))\n"
        "from norml import AdaptedPolicy, Agent, load\n"
        "print(load.__module__, Agent.__module__, AdaptedPolicy.__module__, 'jax' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["[]", "norml.deploy norml.deploy norml.deploy True"]


def test_one_version_and_type_hints_are_shipped():
    assert importlib.metadata.version("norml") == norml.__version__
    assert (Path(norml.__file__).parent / "py.typed").is_file()


def test_the_type_checker_sees_the_public_api(tmp_path):
    api = pytest.importorskip("mypy.api")
    snippet = tmp_path / "uses_norml.py"
    snippet.write_text(
        "from norml import AdaptedPolicy, Agent, envs, load, train\n"
        "reveal_type(load)\nreveal_type(Agent.adapt)\nreveal_type(train)\nreveal_type(envs.make)\n"
        "policy: AdaptedPolicy = load('run')\n"  # load may give an Agent: mypy must say so
    )
    root = Path(__file__).parent.parent
    out, err, status = api.run(["--config-file", str(root / "pyproject.toml"), str(snippet)])
    assert 'Revealed type is "def (path: str | pathlib.Path, checkpoint: int | None =' in out, out + err
    assert "self: norml.deploy.Agent" in out and "-> norml.training.train.TrainResult" in out, out
    assert "-> norml.envs.base.Env" in out, out
    assert 'Incompatible types in assignment (expression has type "Agent | AdaptedPolicy"' in out, out
    assert status == 1 and "has no attribute" not in out, out


def test_ci_runs_exactly_the_readme_test_command():
    root = Path(__file__).resolve().parents[1]
    blocks = (root / "README.md").read_text().split("```\n")
    commands = [b.strip() for b in blocks[1::2][:2]]  # the README opens with the main job, then the tests
    assert commands[0].startswith("python3 -m venv .venv") and "norml train" in commands[0]
    assert commands[1].startswith("python3 -m venv .venv") and "pytest" in commands[1]
    ci = (root / ".ci" / "run").read_text().splitlines()
    assert commands[1] in ci, "the README's test command must be a line of .ci/run"
    # pytest exits 5 when it collects no test, and set -e makes that fail the run
    assert "set -euo pipefail" in ci
