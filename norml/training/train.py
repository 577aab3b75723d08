"""The training loop: compiled chunks of meta-iterations, metrics and the run directory.

Iterations run inside one jitted `fori_loop` per chunk (`iterations_per_call`), so the host
only wakes up to write metrics; the chunk length is a traced value, so a last, shorter chunk
reuses the same compiled program.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

import norml
from norml.config import TrainConfig
from norml.learner import MetaLearner, TrainState


# On CPU, LLVM's -O1 compiles this program ~25 % faster than the default -O2 and runs it as fast.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


class RunDirError(ValueError):
    """The output directory cannot be used (it exists, or cannot be written)."""


@dataclass
class TrainResult:
    out_dir: Path | None
    state: TrainState
    metrics: list[dict] = field(default_factory=list)
    compile_seconds: float = 0.0
    wall_seconds: float = 0.0

    def final(self, key: str, last: int = 50) -> float:
        """Mean of `key` over the last `last` iterations."""
        values = [m[key] for m in self.metrics[-last:]]
        return float(np.mean(values)) if values else float("nan")


def make_chunk_runner(learner: MetaLearner, state: TrainState) -> Callable[[TrainState, int], tuple]:
    """A jitted (state, n) -> (state, metrics[chunk]) running n <= chunk iterations."""
    chunk = learner.config.iterations_per_call
    metric_shapes = jax.eval_shape(learner.iteration, state)[1]

    def run(state, n):
        buffers = jax.tree_util.tree_map(lambda s: jnp.zeros((chunk, *s.shape), s.dtype), metric_shapes)

        def body(i, carry):
            state, buffers = carry
            state, metrics = learner.iteration(state)
            return state, jax.tree_util.tree_map(lambda b, m: b.at[i].set(m), buffers, metrics)

        return jax.lax.fori_loop(0, n, body, (state, buffers))

    return jax.jit(run, compiler_options=COMPILER_OPTIONS if jax.default_backend() == "cpu" else None)


def prepare_run_dir(out_dir: str | Path, force: bool) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"output path {str(out)!r} exists and is not a directory")
    if out.is_dir() and (out / "config.json").exists() and not force:
        raise RunDirError(f"run directory {str(out)!r} already holds a run; choose another --out or pass --force")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise RunDirError(f"cannot write to output directory {str(out)!r}: {exc.strerror}") from None
    return out


def write_json_atomic(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def run_metadata(config: TrainConfig) -> dict:
    return {
        "norml_version": norml.__version__,
        "jax_version": jax.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "backend": jax.default_backend(),
        "config": config.to_dict(),
    }


def iterate_training(config: TrainConfig) -> Iterator[tuple[TrainState, list[dict], float]]:
    """Yields (state, metrics of the chunk, seconds of the chunk) chunk by chunk."""
    learner = MetaLearner.from_config(config)
    state = jax.jit(learner.init)(jax.random.key(config.seed))  # one compile, not ~100 eager ops
    runner = make_chunk_runner(learner, state)
    done = 0
    while done < config.iterations:
        n = min(config.iterations_per_call, config.iterations - done)
        start = time.perf_counter()
        state, buffers = runner(state, n)
        host = jax.device_get(buffers)
        seconds = time.perf_counter() - start
        rows = [{k: v[i].item() for k, v in host.items()} for i in range(n)]
        for i, row in enumerate(rows):
            row["iteration"] = done + i + 1
        done += n
        yield state, rows, seconds


def train(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[dict]], None] | None = None,
) -> TrainResult:
    """Train `config`; with `out_dir`, write config.json and metrics.jsonl there."""
    out = prepare_run_dir(out_dir, force) if out_dir is not None else None
    if out is not None:
        write_json_atomic(out / "config.json", run_metadata(config))
    metrics_file = open(out / "metrics.jsonl", "w") if out is not None else None
    result = TrainResult(out, None)  # type: ignore[arg-type]
    start = time.perf_counter()
    env_steps = 0
    try:
        for chunk_index, (state, rows, seconds) in enumerate(iterate_training(config)):
            if chunk_index == 0:
                result.compile_seconds = seconds  # the first call compiles (and runs one chunk)
            now = time.perf_counter() - start
            for row in rows:
                env_steps += int(row["env_steps"])
                row["env_steps"] = env_steps
                row["wall_time"] = round(now, 4)
                ordered = {k: row[k] for k in ("iteration", "pre_return", "post_return", "env_steps", "wall_time")}
                ordered.update({k: v for k, v in row.items() if k not in ordered})
                result.metrics.append(ordered)
                if metrics_file is not None:
                    metrics_file.write(json.dumps(ordered) + "\n")
            if metrics_file is not None:
                metrics_file.flush()
            result.state = state
            if on_chunk is not None:
                on_chunk(rows)
    finally:
        if metrics_file is not None:
            metrics_file.close()
    result.wall_seconds = time.perf_counter() - start
    return result
