"""Environments: a registry of task families behind one functional interface.

`make(name, **env_kwargs)` builds a registered env; `register(name, factory, ...)` adds one (see
`norml.envs.registry`), and `--env MODULE:NAME` or an installed `norml.envs` entry point adds one
from outside the package. A family is usually a robot under a dynamics perturbation
(`norml.envs.perturbations`).
"""

from __future__ import annotations

import functools

from norml.envs.base import Env, EnvState, Robot, StepResult, Task
from norml.envs.cartpole import CartpoleEnv, CartpoleTask, cartpole_sensor_env
from norml.envs.perturbations import (
    ActionLinearMap,
    ActionRotation,
    ActuatorGain,
    ActuatorPermutation,
    ActuatorSigns,
    Compose,
    ObservationBias,
    Perturbation,
    PerturbedEnv,
    perturb,
)
from norml.envs.point import PointMassEnv, PointTask, point_env
from norml.envs.registry import FIGURE_KINDS, EnvSpec, env_defaults, make, names, register, spec
from norml.errors import UnknownEnvError
from norml.gymnasium_registry import GYMNASIUM, GymnasiumSpec


def _halfcheetah(sim_backend: str = "auto", sim_threads: int = 0) -> Env:
    from norml.envs.halfcheetah import make as make_halfcheetah  # MuJoCo itself loads on first step

    return make_halfcheetah(sim_backend, sim_threads)


_POINT_FIGURES = ("point-trajectories", "point-advantage")
# The built-in families, with the reference's batch sizes (horizons and discounts are the envs' own)
# and their Gymnasium ids (norml.gymnasium_registry.GYMNASIUM, the one table of them).
for _sparse in (False, True):
    _name = "point-sparse" if _sparse else "point-shaped"
    register(
        _name,
        functools.partial(point_env, sparse=_sparse),
        defaults=dict(num_tasks=10, rollouts_per_task=25),
        gymnasium=GYMNASIUM[_name],
        figures=_POINT_FIGURES,
        description=f"point agent, rotated actions, {'sparse' if _sparse else 'shaped'} reward (paper section 6)",
    )
register(
    "cartpole-sensor",
    cartpole_sensor_env,
    defaults=dict(num_tasks=10, rollouts_per_task=25),
    gymnasium=GYMNASIUM["cartpole-sensor"],
    description="cartpole with a biased pole-angle sensor (paper section 7.1)",
)
register(
    "halfcheetah-motor",
    _halfcheetah,
    # the cheetah has two tasks: evaluate both, each with K = 50 rollouts
    defaults=dict(num_tasks=4, rollouts_per_task=50, eval_tasks=2),
    gymnasium=GYMNASIUM["halfcheetah-motor"],
    figures=("pitch",),
    description="half cheetah with swapped hips (paper section 7.2)",
)


def _locomotion(factory: str):
    """A factory that imports norml.envs.locomotion on first use (MuJoCo itself loads on first step)."""

    def make_family(sim_backend: str = "auto", sim_threads: int = 0) -> Env:
        from norml.envs import locomotion

        return getattr(locomotion, factory)(sim_backend, sim_threads)

    make_family.__name__ = make_family.__qualname__ = factory
    return make_family


# Gymnasium's v5 robots (norml.envs.locomotion); two tasks per swap family: evaluate both
_SWAP_DEFAULTS = dict(num_tasks=4, rollouts_per_task=20, eval_tasks=2)
_SENSOR_DEFAULTS = dict(num_tasks=8, rollouts_per_task=20, eval_tasks=4)
for _name, _factory, _defaults, _description in (
    ("ant-swap", "ant_swap_env", _SWAP_DEFAULTS, "Ant-v5 with legs 1 and 2 exchanging actuators"),
    ("hopper-swap", "hopper_swap_env", _SWAP_DEFAULTS, "Hopper-v5 with thigh and foot swapped"),
    ("walker-swap", "walker_swap_env", _SWAP_DEFAULTS, "Walker2d-v5 with the thighs swapped"),
    ("hopper-sensor", "hopper_sensor_env", _SENSOR_DEFAULTS, "Hopper-v5, thigh-angle sensor bias"),
    ("walker-sensor", "walker_sensor_env", _SENSOR_DEFAULTS, "Walker2d-v5, thigh-angle sensor bias"),
    ("ant-reverse", "ant_reverse_env", _SWAP_DEFAULTS, "Ant-v5, every actuator reversed in half"),
    ("hopper-reverse", "hopper_reverse_env", _SWAP_DEFAULTS, "Hopper-v5, every actuator reversed in half the tasks"),
    ("walker-reverse", "walker_reverse_env", _SWAP_DEFAULTS, "Walker2d-v5, every actuator reversed in half the tasks"),
    (
        "halfcheetah-reverse",
        "halfcheetah_reverse_env",
        _SWAP_DEFAULTS,
        "half cheetah, every actuator reversed in half the tasks",
    ),
):
    register(
        _name,
        _locomotion(_factory),
        defaults=_defaults,
        gymnasium=GYMNASIUM[_name],
        description=_description,
    )


__all__ = [
    "FIGURE_KINDS",
    "ActionLinearMap",
    "ActionRotation",
    "ActuatorGain",
    "ActuatorPermutation",
    "ActuatorSigns",
    "CartpoleEnv",
    "CartpoleTask",
    "Compose",
    "Env",
    "EnvSpec",
    "EnvState",
    "GymnasiumSpec",
    "ObservationBias",
    "Perturbation",
    "PerturbedEnv",
    "PointMassEnv",
    "PointTask",
    "Robot",
    "StepResult",
    "Task",
    "UnknownEnvError",
    "cartpole_sensor_env",
    "env_defaults",
    "make",
    "names",
    "perturb",
    "point_env",
    "register",
    "spec",
]
