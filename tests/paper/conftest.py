"""Fixtures of the reproduction's tests (tests/paper/)."""

import importlib
from pathlib import Path

import pytest

PAPER_SCRIPTS = Path(__file__).resolve().parents[2] / "paper" / "scripts"


@pytest.fixture
def paper_script(monkeypatch):
    """paper_script(NAME): paper/scripts/NAME.py imported as a module (the scripts are no package)."""
    monkeypatch.syspath_prepend(str(PAPER_SCRIPTS))
    return importlib.import_module
