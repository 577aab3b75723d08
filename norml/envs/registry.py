"""The env registry: one registration carries everything the rest of norml needs about an env.

    from norml import envs
    envs.register("my-reach", MyReachEnv, defaults={"num_tasks": 8}, gymnasium="my/Reach-v0")
    env = envs.make("my-reach", goal_radius=0.2)   # factory(**env_kwargs)

Names resolve in this order: registered names; `MODULE:NAME`, which imports MODULE (whose import
registers NAME) as `gymnasium.make` does; then the installed entry points of the group
`norml.envs`, each a callable that registers one or more envs when called with no arguments.
A run stores the name as given, so a run of `my_pkg.envs:my-reach` re-imports `my_pkg.envs` when
it is evaluated, adapted, resumed or drawn, with no edit to norml.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import os
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from norml.envs.base import Env
from norml.errors import UnknownEnvError
from norml.gymnasium_registry import GymnasiumSpec, register_id

ENTRY_POINT_GROUP = "norml.envs"
# The figure kinds beyond those every env has (learning curves, adaptation vs rollouts, report).
FIGURE_KINDS = (
    "point-trajectories",  # 2-D positions in the info (or observations) of a point-like agent
    "point-advantage",  # A_psi over the action angle: 2-D actions on a point-like agent
    "pitch",  # a "pitch" entry in the env's StepResult.info (the half cheetah's body angle)
)


@dataclass(frozen=True)
class EnvSpec:
    """A registered env: its factory and what training, deployment and figures need to know."""

    name: str
    factory: Callable[..., Env]  # factory(**env_kwargs) -> Env
    defaults: Mapping[str, Any] = field(default_factory=dict)  # TrainConfig fields for this env
    gymnasium: GymnasiumSpec | None = None
    figures: frozenset[str] = frozenset()
    description: str = ""

    def make(self, **env_kwargs: Any) -> Env:
        """The env for these options; an unknown option is an UnknownEnvError naming it."""
        try:
            inspect.signature(self.factory).bind(**env_kwargs)
        except TypeError as exc:
            raise UnknownEnvError(f"env {self.name!r} does not take the options {sorted(env_kwargs)}: {exc}") from None
        except ValueError:  # a builtin without a signature: let the call itself check
            pass
        return self.factory(**env_kwargs)


_lock = threading.Lock()
_REGISTRY: dict[str, EnvSpec] = {}
_entry_points_loaded = False


def register(
    name: str,
    factory: Callable[..., Env],
    *,
    defaults: Mapping[str, Any] | None = None,
    gymnasium: GymnasiumSpec | str | None = None,
    figures: frozenset[str] | set[str] | tuple[str, ...] = frozenset(),
    description: str = "",
    replace: bool = False,
) -> EnvSpec:
    """Register the env family `name`: `factory(**env_kwargs)` returns an `Env`.

    `defaults` are TrainConfig fields (num_tasks, rollouts_per_task, horizon, discount, ...)
    for this env, applied over the field defaults and under presets, config files and flags;
    horizon and discount default to the env's own. `gymnasium` (a GymnasiumSpec, or just an id
    for the generic adapter) makes the env a Gymnasium env; `figures` names the extra figure
    kinds it supports (FIGURE_KINDS). Registering a taken name is an error unless `replace`.
    Returns the EnvSpec.
    """
    if not isinstance(name, str) or not name or ":" in name or name != name.strip():
        raise UnknownEnvError(f"env name {name!r} must be a non-empty string without ':' or surrounding spaces")
    if not callable(factory):
        raise UnknownEnvError(f"env {name!r}: factory {factory!r} is not callable")
    unknown = set(figures) - set(FIGURE_KINDS)
    if unknown:
        raise UnknownEnvError(f"env {name!r}: unknown figure kinds {sorted(unknown)}; known: {', '.join(FIGURE_KINDS)}")
    if isinstance(gymnasium, str):
        gymnasium = GymnasiumSpec(gymnasium)
    spec = EnvSpec(
        name,
        factory,
        MappingProxyType(dict(defaults or {})),
        gymnasium,
        frozenset(figures),
        description,
    )
    with _lock:
        if name in _REGISTRY and not replace and _REGISTRY[name] != spec:
            raise UnknownEnvError(f"env {name!r} is already registered (pass replace=True to replace it)")
        _REGISTRY[name] = spec
    if gymnasium is not None:
        register_id(name, gymnasium)
    return spec


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for entry_point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            register_all = entry_point.load()
            register_all()
        except Exception as exc:  # a broken plugin must name itself, not break every env
            raise UnknownEnvError(
                f"the {ENTRY_POINT_GROUP} entry point {entry_point.name!r} ({entry_point.value}) failed: {exc}"
            ) from exc


def _import_from_here(module: str) -> None:
    """Import `module`, also from the working directory: a console script (`norml train`) does not
    have it on sys.path, unlike `python -m` or `python script.py`, so that `--env
    examples.custom_env:NAME` works from the folder that holds `examples/` either way."""
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as exc:
        here = os.getcwd()
        top = module.partition(".")[0]
        if exc.name != top or here in sys.path or "" in sys.path:
            raise
        sys.path.append(here)  # after everything installed: a local folder never shadows a package
        importlib.import_module(module)


def spec(name: str) -> EnvSpec:
    """The registration of `name` (importing MODULE first for `MODULE:NAME`)."""
    if not isinstance(name, str):
        raise UnknownEnvError(f"env name must be a string, got {name!r}")
    if name in _REGISTRY:
        return _REGISTRY[name]
    if ":" in name:
        module, _, short = name.partition(":")
        try:
            _import_from_here(module)
        except ImportError as exc:
            raise UnknownEnvError(f"env {name!r}: cannot import module {module!r} ({exc})") from None
        if short not in _REGISTRY:
            raise UnknownEnvError(f"env {name!r}: importing {module!r} registered no env {short!r}")
        return _REGISTRY[short]
    _load_entry_points()
    if name in _REGISTRY:
        return _REGISTRY[name]
    raise UnknownEnvError(f"unknown env {name!r}; choose one of: {', '.join(names())} (or MODULE:NAME)")


def make(name: str, **env_kwargs: Any) -> Env:
    """Build the env registered under `name` with its options `env_kwargs`."""
    return spec(name).make(**env_kwargs)


def names() -> tuple[str, ...]:
    """Every registered env name (entry-point plugins included), in registration order."""
    _load_entry_points()
    return tuple(_REGISTRY)


def env_defaults(name: str, **env_kwargs: Any) -> dict[str, Any]:
    """TrainConfig defaults for `name`: the env's horizon and discount under the registration's own."""
    registration = spec(name)
    env = registration.make(**env_kwargs)
    return {"horizon": env.horizon, "discount": env.discount, **registration.defaults}
