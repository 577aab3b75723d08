"""The package around the code: its public API, a light import, one version, shipped type hints."""

import ast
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


def _docstring_offenders(root: Path) -> list[str]:
    """Takes the repository root; returns `path:line name` for each module, public name or docs page gap."""
    sources = {p: ast.parse(p.read_text()) for p in sorted((root / "norml").rglob("*.py"))}
    classes: dict[str, list[ast.ClassDef]] = {}
    for tree in sources.values():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                classes.setdefault(node.name, []).append(node)

    def base_names(cls: ast.ClassDef) -> list[str]:
        names = []
        for base in cls.bases:
            base = base.value if isinstance(base, ast.Subscript) else base
            if isinstance(base, ast.Name):
                names.append(base.id)
            elif isinstance(base, ast.Attribute):
                names.append(base.attr)
        return names

    def documented_in_a_base(cls: ast.ClassDef, name: str, seen: set[str]) -> bool:
        for base in base_names(cls):
            if base in seen:
                continue
            seen.add(base)
            for parent in classes.get(base, []):
                methods = [n for n in parent.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
                if any(m.name == name and ast.get_docstring(m) for m in methods):
                    return True
                if documented_in_a_base(parent, name, seen):
                    return True
        return False

    def exempt(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
        decorators = [ast.unparse(d) for d in fn.decorator_list]
        return any(d in ("overload", "typing.overload") or d.endswith((".setter", ".deleter")) for d in decorators)

    pages = "\n".join(p.read_text() for p in sorted((root / "docs" / "api").glob("*.md")))
    referenced = {line.split(":::", 1)[1].strip() for line in pages.splitlines() if line.startswith(":::")}
    offenders = []
    for path, tree in sources.items():
        rel = path.relative_to(root)
        parts = rel.with_suffix("").parts
        if parts[:2] == ("norml", "cli") or parts[-1] == "__main__":
            continue
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if ast.get_docstring(tree) is None:
            offenders.append(f"{rel}:1 module {module}")
        if module not in referenced:
            offenders.append(f"{rel}:1 ::: {module} (no docs/api page)")
        for node in tree.body:
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            if node.name.startswith("_"):
                continue
            is_class = isinstance(node, ast.ClassDef)
            if ast.get_docstring(node) is None and (is_class or not exempt(node)):
                offenders.append(f"{rel}:{node.lineno} {node.name}")
            if not is_class:
                continue
            for sub in node.body:
                if not isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)) or sub.name.startswith("_"):
                    continue
                if ast.get_docstring(sub) or exempt(sub) or documented_in_a_base(node, sub.name, set()):
                    continue
                offenders.append(f"{rel}:{sub.lineno} {node.name}.{sub.name}")
    return offenders


def test_every_public_name_of_norml_has_a_docstring_and_every_module_a_reference_page():
    offenders = _docstring_offenders(Path(__file__).resolve().parents[1])
    assert not offenders, "missing docstrings or docs/api pages:\n" + "\n".join(offenders)
