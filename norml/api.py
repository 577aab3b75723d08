"""The Python entry point: `norml.train(env, ...)` for a registered env, an env object or a config.

    import norml
    result = norml.train("point-shaped", "norml", iterations=300, out="runs/ps")
    result = norml.train(MyEnv(), "norml", num_tasks=8)          # an Env object
    results = norml.train("cartpole-sensor", "dr", seeds=[0, 1, 2])  # one vmapped program

The config resolves as on the command line: field defaults < the env's registered defaults <
the (env, algo) preset where one exists < `config` < `fields`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from norml import envs
from norml.config import TrainConfig
from norml.envs.base import Env
from norml.errors import ConfigError
from norml.presets import resolve_config
from norml.training.train import TrainResult, train_runs

Metrics = list[dict[str, Any]]


def _env_name(env: str | Env) -> str:
    """The registered name of `env`; an Env object is registered under its name (in this process)."""
    if isinstance(env, str):
        return env
    if not isinstance(env, Env):
        raise ConfigError(f"env must be a registered name or an norml.envs.Env, got {type(env).__name__}")
    if env.name in envs.names():
        if envs.make(env.name) != env:
            raise ConfigError(f"env name {env.name!r} is registered for a different env; rename yours")
    else:
        envs.register(env.name, lambda: env, description=f"registered by norml.train: {env!r}")
    return env.name


def train(
    env: str | Env | TrainConfig,
    algo: str = "norml",
    *,
    config: TrainConfig | dict[str, Any] | None = None,
    out: str | Path | None = None,
    seeds: Sequence[int] | None = None,
    callback: Callable[[Metrics], None] | None = None,
    resume: bool = False,
    force: bool = False,
    network: str | None = None,
    **fields: Any,
) -> TrainResult | list[TrainResult]:
    """Meta-train `algo` on `env` and return the result (a list of them with `seeds`).

    `env`: a registered name (or MODULE:NAME), an `Env` object, or a full `TrainConfig` (then
    `algo`, `config` and `network` are ignored and `fields` override it). `config`: a
    TrainConfig or a dict of fields applied after the preset. `out`: the run directory
    (config.json, metrics.jsonl, checkpoints; `out/seed_<s>/` with `seeds`); None keeps
    everything in memory. `callback(rows)` gets the metric rows of every compiled chunk (with
    `seeds`: one list of rows per seed). `fields`: config fields, e.g. iterations=300.
    """
    if isinstance(env, TrainConfig):
        resolved = env.replace(**fields) if fields else env
        resolved = TrainConfig.from_dict(resolved.to_dict())  # coerced and validated
    else:
        name = _env_name(env)
        file_fields = config.to_dict() if isinstance(config, TrainConfig) else dict(config or {})
        for key in ("env", "algo"):
            file_fields.pop(key, None)
        resolved = resolve_config(name, algo, file_fields, fields, network)
    if seeds is not None:
        seeds = [int(s) for s in seeds]
    return train_runs(resolved, out, seeds=seeds, force=force, resume=resume, on_chunk=callback)
