"""The Gymnasium ids (`norml/...`) of the built-in envs, and the one place that registers an id.

`GYMNASIUM` is the only table of the built-in families' Gymnasium registrations:
`norml.envs` passes each entry to `norml.envs.register`, and `import norml` registers them all
through `register_gymnasium_envs`, before (and without) importing `norml.envs`. Entry points
are strings, so registering imports neither JAX nor any simulator (MuJoCo included):
`gymnasium.make` imports an env's module only when that env is built.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

ADAPTER = "norml.envs.gymnasium_adapter:FunctionalGymEnv"  # steps a registered functional env


@dataclass(frozen=True)
class GymnasiumSpec:
    """How `norml rollout` reaches the env through Gymnasium.

    `entry_point` None registers norml's generic adapter (`norml.envs.gymnasium_adapter`), which
    steps the functional env itself. `kwargs` go to `gymnasium.make` (with the task); `task_kwarg`
    is the keyword that takes the task, and `task_meaning` says in which units (shown by
    `norml rollout --help`).
    """

    id: str
    entry_point: str | None = None
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    task_kwarg: str = "task"
    task_meaning: str = "the task's values, in order (comma-separated)"


# env name -> its Gymnasium registration, for every built-in family with one
GYMNASIUM: dict[str, GymnasiumSpec] = {
    **{
        name: GymnasiumSpec(
            "norml/MovePoint-v0",
            "norml.envs.gymnasium_envs:MovePointEnv",
            {"sparse": sparse},
            "rotation",
            "action rotation in radians",
        )
        for name, sparse in (("point-shaped", False), ("point-sparse", True))
    },
    "cartpole-sensor": GymnasiumSpec(
        "norml/CartpoleSensorBias-v0",
        "norml.envs.gymnasium_envs:CartpoleSensorBiasEnv",
        {},
        "bias",
        "pole-angle sensor bias in radians",
    ),
    "halfcheetah-motor": GymnasiumSpec(
        "norml/HalfCheetahMotor-v0",
        "norml.envs.gymnasium_cheetah:HalfCheetahMotorEnv",
        {},
        "swap",
        "1 = thigh motors swapped, 0 = not",
    ),
    # Gymnasium's v5 robots (norml.envs.locomotion), through the generic adapter
    **{
        name: GymnasiumSpec(f"norml/{env_id}-v0")
        for name, env_id in (
            ("ant-swap", "AntSwap"),
            ("hopper-swap", "HopperSwap"),
            ("walker-swap", "WalkerSwap"),
            ("hopper-sensor", "HopperSensor"),
            ("walker-sensor", "WalkerSensor"),
            ("ant-reverse", "AntReverse"),
            ("hopper-reverse", "HopperReverse"),
            ("walker-reverse", "WalkerReverse"),
            ("halfcheetah-reverse", "HalfCheetahReverse"),
        )
    },
}


def gymnasium_entry(name: str, spec: GymnasiumSpec) -> tuple[str, dict[str, Any]]:
    """(entry point, kwargs) under which the env `name`'s Gymnasium id `spec.id` is registered."""
    if spec.entry_point is None:  # the generic adapter, told which env it steps
        return ADAPTER, {"env": name}
    return spec.entry_point, {}  # a hand-written Gymnasium env


def register_id(name: str, spec: GymnasiumSpec) -> None:
    """Register `spec.id` with Gymnasium for the env `name` (nothing without Gymnasium installed).

    Idempotent: an id already registered the same way is left as it is.
    """
    try:
        import gymnasium
    except ImportError:  # Gymnasium is only needed for the Gymnasium API, not for training
        return
    entry, kwargs = gymnasium_entry(name, spec)
    existing = gymnasium.registry.get(spec.id)
    if existing is None or (existing.entry_point, existing.kwargs) != (entry, kwargs):
        # no max_episode_steps: each env truncates at its own horizon (10 or 100 for the point)
        gymnasium.register(id=spec.id, entry_point=entry, kwargs=kwargs)


def register_gymnasium_envs() -> None:
    """Register every id of `GYMNASIUM` (idempotent)."""
    for name, spec in GYMNASIUM.items():
        register_id(name, spec)
