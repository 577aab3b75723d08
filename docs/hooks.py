"""MkDocs hook (mkdocs.yml `hooks:`): shapes in docstrings are not cross-references.

Docstrings write shapes and indices in brackets, `[n][n]` or `matrix[i][j]`, which Markdown reads
as a reference link and autorefs then reports as a missing target, failing the strict build. A
reference whose target does not name a norml object (`norml.` or `norml`) is such a shape: its
warning is dropped. Every other missing target still fails the build.
"""

from __future__ import annotations

import logging
import re

_MISSING = re.compile(r"Could not find cross-reference target '([^']*)'")


def _keep(record: logging.LogRecord) -> bool:
    match = _MISSING.search(record.getMessage())
    return match is None or match.group(1).split(".")[0] == "norml"


def on_startup(command: str, dirty: bool) -> None:
    logging.getLogger("mkdocs.plugins.mkdocs_autorefs._internal.plugin").addFilter(_keep)
