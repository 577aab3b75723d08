"""The Python entry point: `norml.train(env, ...)` for a registered env, an env object or a config.

    import norml
    result = norml.train("point-shaped", "norml", iterations=300, out="runs/ps")
    result = norml.train(MyEnv(), "norml", num_tasks=8)          # an Env object
    results = norml.train("cartpole-sensor", "dr", seeds=[0, 1, 2])  # one vmapped program
    result = norml.train("point-shaped", "norml", progress=True)  # a text bar on stderr

The config resolves as on the command line: field defaults < the env's registered defaults <
the (env, algo) preset where one exists < `config` < `fields`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from norml import envs
from norml.config import TrainConfig
from norml.envs.base import Env
from norml.errors import ConfigError
from norml.presets import resolve_config
from norml.training.train import TrainResult
from norml.training.train import train as train_configs

Metrics = list[dict[str, Any]]
Progress = Callable[[int, int, dict[str, Any]], None]  # (iteration reached, total iterations, latest metrics)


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
    progress: Progress | bool | None = None,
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
    `seeds`: one list of rows per seed). `progress`: True for a text progress bar on stderr
    (iterations, the latest pre/post-adaptation returns, an estimate of the time left), or
    `progress(iteration, total, metrics)`, called after every compiled chunk with the iteration
    reached (increasing; a resumed run starts past 0), config.iterations and the latest metrics
    row (with `seeds`: each number averaged over the seeds); None or False: silent.
    `fields`: config fields, e.g. iterations=300.
    """
    if not (progress is None or isinstance(progress, bool) or callable(progress)):
        raise ConfigError(f"progress must be True, False, None or a callable, got {type(progress).__name__}")
    if isinstance(env, TrainConfig):
        resolved = env.replace(**fields) if fields else env
        resolved = TrainConfig.from_dict(resolved.to_dict())  # coerced and validated
    else:
        name = _env_name(env)
        file_fields = config.to_dict() if isinstance(config, TrainConfig) else dict(config or {})
        for key in ("env", "algo"):
            file_fields.pop(key, None)
        resolved = resolve_config(name, algo, file_fields, fields, network)
    configs = resolved if seeds is None else [resolved.replace(seed=int(s)) for s in seeds]
    report, close = _progress(progress, resolved, several=seeds is not None)
    on_chunk = callback
    if report is not None:

        def on_chunk(chunk) -> None:
            if callback is not None:
                callback(chunk)
            report(chunk)

    try:
        return train_configs(configs, out, force=force, resume=resume, on_chunk=on_chunk)
    finally:
        close()


def _latest(chunk, several: bool) -> dict[str, Any]:
    """The chunk's last metrics row; with several seeds, each number averaged over them."""
    if not several:
        return dict(chunk[-1])
    rows = [seed_rows[-1] for seed_rows in chunk]
    latest = dict(rows[0])
    for key in rows[0]:
        values = [r.get(key) for r in rows]
        if key != "iteration" and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            latest[key] = sum(values) / len(values)
    return latest


def _progress(progress: Progress | bool | None, config: TrainConfig, several: bool):
    """(chunk -> None, close) for `progress`, or (None, a no-op) when it is off."""
    from norml import parallel

    if progress is None or progress is False or not parallel.is_writer():  # process 0 reports
        return None, lambda: None
    total = config.iterations
    if callable(progress):
        callback = progress

        def call(chunk) -> None:
            latest = _latest(chunk, several)
            callback(int(latest["iteration"]), total, latest)

        return call, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=f"{config.env} {config.algo}", unit="it", file=sys.stderr, dynamic_ncols=True)
    bar.set_postfix_str("compiling the training program (seconds to minutes, once)", refresh=True)

    def draw(chunk) -> None:
        latest = _latest(chunk, several)
        bar.set_postfix(pre=f"{latest['pre_return']:.3f}", post=f"{latest['post_return']:.3f}", refresh=False)
        bar.update(int(latest["iteration"]) - bar.n)  # a resumed run jumps to its iteration

    return draw, bar.close
