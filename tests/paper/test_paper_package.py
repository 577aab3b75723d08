"""The package norml_paper: every public module, class and function has a docstring."""

import ast
from pathlib import Path

import norml_paper


def _undocumented(path: Path) -> list[str]:
    """The public functions, classes and methods of the module at `path` (and the module) without a docstring."""
    tree = ast.parse(path.read_text(), str(path))
    missing = [] if ast.get_docstring(tree) else ["the module"]
    for node in tree.body:
        members = node.body if isinstance(node, ast.ClassDef) else []
        for item in [node, *members]:
            public = isinstance(item, ast.FunctionDef | ast.ClassDef) and not item.name.startswith("_")
            if public and not ast.get_docstring(item):
                missing.append(f"{item.name} (line {item.lineno})")
    return missing


def test_every_public_name_of_norml_paper_has_a_docstring():
    root = Path(norml_paper.__file__).parent
    modules = sorted(root.rglob("*.py"))
    assert {"experiments.py", "figures.py", "table.py", "measure.py"} <= {p.name for p in modules}
    missing = {str(p.relative_to(root)): m for p in modules if (m := _undocumented(p))}
    assert missing == {}
