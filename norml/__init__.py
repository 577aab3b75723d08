"""norml: No-Reward Meta Learning (Yang et al., AAMAS 2019) in JAX."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from norml.gymnasium_registry import register_gymnasium_envs as _register_gymnasium_envs

__version__ = "0.1.0"  # the one source of the version (pyproject.toml reads it)

_register_gymnasium_envs()  # the norml/... Gymnasium ids exist once norml is imported

if TYPE_CHECKING:  # what IDEs and type checkers see; at run time each loads on first use (they import JAX)
    from norml import envs
    from norml.api import train
    from norml.deploy import AdaptedPolicy, Agent, DeployError, load, record
    from norml.errors import NonFiniteError, NormlError, Preempted
    from norml.training.train import TrainResult

__all__ = [
    "AdaptedPolicy",
    "Agent",
    "DeployError",
    "NonFiniteError",
    "NormlError",
    "Preempted",
    "TrainResult",
    "__version__",
    "envs",
    "load",
    "record",
    "train",
]

# public name -> the module that defines it; `import norml` itself stays light (no JAX)
_LAZY = {
    "load": "norml.deploy",
    "record": "norml.deploy",
    "Agent": "norml.deploy",
    "AdaptedPolicy": "norml.deploy",
    "DeployError": "norml.deploy",
    "NormlError": "norml.errors",
    "NonFiniteError": "norml.errors",
    "Preempted": "norml.errors",
    "train": "norml.api",
    "TrainResult": "norml.training.train",
}


def __getattr__(name: str) -> Any:
    if name == "envs":
        return importlib.import_module("norml.envs")
    if name not in _LAZY:
        raise AttributeError(f"module 'norml' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
