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


# fig4's trainings (norml and maml-laf on the shaped point task, seed 0) at the smallest sizes that
# still train, evaluate, checkpoint and draw every figure: the experiment logic, not the numbers
TINY_SIZES = {"num_tasks": 2, "rollouts_per_task": 3, "eval_tasks": 2, "policy_hidden": (8,), "advantage_hidden": (8,)}


@pytest.fixture
def tiny_fig4(monkeypatch):
    """The name of an experiment that is fig4 with TINY_SIZES, in EXPERIMENTS for this test."""
    import dataclasses

    from norml_paper.experiments import EXPERIMENTS

    tiny = dataclasses.replace(EXPERIMENTS["fig4"], name="tiny-fig4", overrides=TINY_SIZES)
    monkeypatch.setitem(EXPERIMENTS, tiny.name, tiny)
    return tiny.name
