"""Environments: a registry of task families behind one functional interface."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from norml.envs.base import Env, EnvState, StepResult, Task
from norml.envs.cartpole import CartpoleSensorEnv, CartpoleTask
from norml.envs.point import PointEnv, PointTask
from norml.errors import UnknownEnvError

if TYPE_CHECKING:
    from norml.config import TrainConfig

# name -> factory(config or None); a factory reads the env-specific fields of the config
# (simulator backend, observation options) and imports heavy simulators lazily.
_REGISTRY: dict[str, Callable[[TrainConfig | None], Env]] = {
    "point-shaped": lambda config: PointEnv(sparse=False),
    "point-sparse": lambda config: PointEnv(sparse=True),
    "cartpole-sensor": lambda config: CartpoleSensorEnv(
        reference_observation=config is not None and config.cartpole_reference_observation
    ),
    "halfcheetah-motor": lambda config: _halfcheetah(config),
}


def _halfcheetah(config):
    from norml.envs.halfcheetah import make as make_halfcheetah  # MuJoCo itself loads on first step

    return make_halfcheetah(config)


ENV_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make(name: str, config: TrainConfig | None = None) -> Env:
    """Build the environment registered under `name` (options from `config` where given)."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise UnknownEnvError(f"unknown env {name!r}; choose one of: {', '.join(ENV_NAMES)}") from None
    return factory(config)


__all__ = [
    "Env",
    "EnvState",
    "StepResult",
    "Task",
    "PointEnv",
    "PointTask",
    "CartpoleSensorEnv",
    "CartpoleTask",
    "ENV_NAMES",
    "make",
]
