"""The README as a newcomer reads it: its quick start runs as pasted, and its links and the docs' resolve.

The quick start runs in a fresh process in an empty folder (a process is what "runs as pasted"
means: nothing of this test's interpreter leaks into it), on this checkout's code. One textual
substitution shrinks its training budget so that the test takes seconds, not a minute:
`iterations=1000` becomes `iterations=3`. The rest of the snippet is run exactly as the README
shows it.
"""

from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import norml

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
BUDGET = ("iterations=1000", "iterations=3")  # the documented substitution: the README's budget -> a tiny one


def python_snippets(path: Path) -> list[str]:
    """The ```python blocks of a markdown file, in order."""
    return re.findall(r"^```python\n(.*?)^```$", path.read_text(), flags=re.S | re.M)


def quick_start() -> str:
    snippets = python_snippets(README)
    assert snippets, "the README has no python snippet"
    return snippets[0]


def test_the_quick_start_is_the_one_getting_started_explains():
    assert quick_start() in python_snippets(DOCS / "getting-started.md")
    assert quick_start().count(BUDGET[0]) == 1, f"the quick start must train with {BUDGET[0]} (once)"


@pytest.mark.slow
def test_the_readme_quick_start_runs_as_pasted(tmp_path):
    script = tmp_path / "quickstart.py"
    script.write_text(quick_start().replace(*BUDGET))
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)  # this checkout's norml
    proc = subprocess.run(
        [sys.executable, script.name], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, f"the quick start exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    assert re.search(r"return of the meta-policy -?\d+\.\d\d, adapted -?\d+\.\d\d", proc.stdout), proc.stdout
    assert (tmp_path / "runs" / "point-shaped" / "checkpoints").is_dir()


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def relative_links(path: Path) -> list[str]:
    """The targets of the markdown links and images of `path` that name a file (no URL, no bare anchor),
    outside code blocks and code spans."""
    text = re.sub(r"^```.*?^```$", "", path.read_text(), flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    targets = [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]
    return [t.split("#", 1)[0] for t in targets]


PAGES = [README, *sorted(DOCS.rglob("*.md"))]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_names_an_existing_file(page):
    missing = [t for t in relative_links(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to files that do not exist: {missing}"


def test_the_link_check_sees_links_and_skips_code_and_urls(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "[a](docs/a.md) ![b](figures/b.png) [c](https://example.org/c.md) [d](#anchor) [e](e.md#part)\n"
        "`[f](f.md)`\n```\n[g](g.md)\n```\n"
    )
    assert relative_links(page) == ["docs/a.md", "figures/b.png", "e.md"]


def test_the_readme_counts_the_verdicts_of_the_claims_table():
    page = (DOCS / "reproduction" / "claims.md").read_text()
    rows = [line for line in page.splitlines() if line.startswith("| ") and line.endswith("** |")]
    counts = collections.Counter(
        ("beyond the paper" if "| beyond the paper |" in row else "the paper's sections 6-7", row.rsplit("**", 2)[1])
        for row in rows
    )
    table = re.search(
        r"^\| claims \| hold \| do not hold \| inconclusive \| not run yet \|\n\|.*\n((?:\|.*\n)+)",
        README.read_text(),
        flags=re.M,
    )
    assert table, "the README's summary of the claims table is missing"
    for line in table.group(1).splitlines():
        group, *numbers = (cell.strip() for cell in line.strip("|").split("|"))
        statuses = ("holds", "does not hold", "inconclusive", "not run yet")
        assert [int(n) for n in numbers] == [counts[group, s] for s in statuses], f"the README's row {group!r}"
    assert sum(counts.values()) == len(rows) > 0


def test_every_public_name_of_norml_is_in_the_api_reference():
    griffe = pytest.importorskip("griffe", reason="the docs extra (mkdocstrings' griffe) is not installed")
    package = griffe.load("norml", search_paths=[str(ROOT)])  # statically, as mkdocstrings reads it
    # a name mkdocstrings cannot see (say, one that only `__getattr__` provides) is silently left out
    # of the API page: import it under `if TYPE_CHECKING:` in norml/__init__.py as the others are
    missing = [name for name in norml.__all__ if name not in package.members]
    assert not missing, f"norml.__all__ names that the API reference cannot document: {missing}"
    assert re.search(r"^::: norml$", (DOCS / "api" / "index.md").read_text(), flags=re.M)
