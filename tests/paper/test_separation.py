"""The library never imports the reproduction: no module under norml/ imports norml_paper."""

import ast
from pathlib import Path

import norml

REPRODUCTION = "norml_paper"


def _imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, module) of every import in `tree`, at any depth (inside functions too)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def test_no_module_of_norml_imports_the_reproduction():
    root = Path(norml.__file__).parent
    modules = sorted(root.rglob("*.py"))
    assert len(modules) > 50  # the walk finds the library
    offenders = [
        f"{path.relative_to(root.parent)}:{line}: imports {name}"
        for path in modules
        for line, name in _imported_modules(ast.parse(path.read_text(), str(path)))
        if name == REPRODUCTION or name.startswith(REPRODUCTION + ".")
    ]
    assert offenders == []


def test_the_walk_sees_an_import_of_the_reproduction_anywhere():
    code = "def f():\n    import norml_paper.claims\n\nfrom norml_paper import experiments\n"
    assert _imported_modules(ast.parse(code)) == [(4, "norml_paper"), (2, "norml_paper.claims")]
