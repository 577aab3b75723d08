"""The training loop: compiled chunks of meta-iterations, metrics and the run directory.

Iterations run inside one jitted `fori_loop` per chunk (`iterations_per_call`), so the host
only wakes up to write metrics; the chunk length is a traced value, so a last, shorter chunk
reuses the same compiled program.
"""

from __future__ import annotations

import json
import math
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
from norml.evaluation import mean_and_half_width
from norml.learner import MetaLearner, TrainState
from norml.training import checkpoint


# On CPU, LLVM's -O1 compiles this program ~25 % faster than the default -O2 and runs it as fast.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


class NonFiniteError(RuntimeError):
    """Training produced a NaN or Inf; nothing of that iteration was saved."""


# checked in this order: the first non-finite quantity of an iteration is the one reported
_FINITE_CHECKS = (
    ("pre_return", "the meta-policy's returns (pre_return)"),
    ("post_return", "the adapted policies' returns (post_return)"),
    ("outer_loss", "the outer loss"),
    ("grad_norm", "the meta-gradient"),
)


def _first_nonfinite(rows: list[dict]) -> tuple[int, str] | None:
    for index, row in enumerate(rows):
        for key, what in _FINITE_CHECKS:
            if not math.isfinite(row[key]):
                return index, what
        if not row["parameters_finite"]:
            return index, "the meta-parameters after the update"
    return None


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


EVAL_SEED = 1_000_003  # evaluation draws its own randomness: it never shifts training's RNG


def _boundaries(config: TrainConfig, done: int) -> int:
    """The end of the next chunk: chunks stop at every evaluation and checkpoint iteration."""
    end = min(done + config.iterations_per_call, config.iterations)
    for every in (config.eval_every, config.checkpoint_every):
        if every > 0:
            end = min(end, (done // every + 1) * every)
    return end


def make_evaluator(learner: MetaLearner) -> Callable[[TrainState], dict]:
    """A jitted held-out evaluation: mean returns and 95 % CI half-widths before/after adaptation."""
    tasks = learner.env.heldout_tasks(learner.config.eval_tasks)
    run = jax.jit(lambda params, key: learner.evaluate(params, tasks, key))

    def evaluate(state: TrainState) -> dict:
        key = jax.random.fold_in(jax.random.key(EVAL_SEED), int(state.iteration))
        out = jax.device_get(run(state.params, key))
        pre, pre_hw = mean_and_half_width(out["pre_returns"])
        post, post_hw = mean_and_half_width(out["post_returns"])
        return {"eval_pre_return": pre, "eval_pre_return_ci95": pre_hw, "eval_post_return": post, "eval_post_return_ci95": post_hw}

    return evaluate


def iterate_training(config: TrainConfig, state: TrainState | None = None) -> Iterator[tuple[TrainState, list[dict], float]]:
    """Yields (state, metrics of the chunk, seconds of the chunk) chunk by chunk, from `state` if given."""
    learner = MetaLearner.from_config(config)
    if state is None:
        state = jax.jit(learner.init)(jax.random.key(config.seed))  # one compile, not ~100 eager ops
    runner = make_chunk_runner(learner, state)
    evaluate = make_evaluator(learner) if config.eval_every > 0 else None
    done = int(state.iteration)
    while done < config.iterations:
        end = _boundaries(config, done)
        start = time.perf_counter()
        state, buffers = runner(state, end - done)
        host = jax.device_get(buffers)
        rows = [{k: v[i].item() for k, v in host.items()} for i in range(end - done)]
        for i, row in enumerate(rows):
            row["iteration"] = done + i + 1
        done = end
        if evaluate is not None and (done % config.eval_every == 0 or done == config.iterations):
            rows[-1].update(evaluate(state))  # the held-out returns of the parameters after `done` iterations
        yield state, rows, time.perf_counter() - start


def _read_metrics(path: Path, upto: int) -> list[dict]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                break  # a line cut by a crash: everything after it is redone
            if row.get("iteration", upto + 1) > upto:
                break
            rows.append(row)
    return rows


def train(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[dict]], None] | None = None,
    resume: bool = False,
) -> TrainResult:
    """Train `config`; with `out_dir`, write config.json, metrics.jsonl and checkpoints there.

    With `resume`, continue the run in `out_dir` from its latest checkpoint: metrics rows after
    the checkpoint are dropped and redone, so the result equals an uninterrupted run's.
    """
    out = Path(out_dir) if out_dir is not None else None
    state, kept = None, []
    if resume:
        if out is None:
            raise RunDirError("resume needs the run directory")
        state, _ = checkpoint.load(checkpoint.latest_dir(out), config)
        kept = _read_metrics(out / "metrics.jsonl", int(state.iteration))
        if len(kept) != int(state.iteration):
            raise RunDirError(f"metrics.jsonl in {str(out)!r} has {len(kept)} rows for a checkpoint at iteration {int(state.iteration)}")
        write_json_atomic(out / "config.json", run_metadata(config))  # overrides given on resume are recorded
        tmp = out / "metrics.jsonl.tmp"
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(tmp, out / "metrics.jsonl")
    elif out is not None:
        prepare_run_dir(out, force)
        write_json_atomic(out / "config.json", run_metadata(config))
    metrics_file = open(out / "metrics.jsonl", "a" if resume else "w") if out is not None else None
    result = TrainResult(out, state, metrics=list(kept))  # type: ignore[arg-type]
    env_steps = kept[-1]["env_steps"] if kept else 0
    wall_offset = kept[-1]["wall_time"] if kept else 0.0
    start = time.perf_counter()
    try:
        for chunk_index, (state, rows, seconds) in enumerate(iterate_training(config, state)):
            if chunk_index == 0:
                result.compile_seconds = seconds  # the first call compiles (and runs one chunk)
            now = wall_offset + time.perf_counter() - start
            bad = _first_nonfinite(rows)
            if bad is not None:
                bad_iteration = rows[bad[0]]["iteration"]
                rows = rows[: bad[0]]  # the good iterations before it are kept in metrics.jsonl
            for row in rows:
                del row["parameters_finite"]
                env_steps += int(row["env_steps"])
                row["env_steps"] = env_steps
                row["wall_time"] = round(now, 4)
                ordered = {k: row[k] for k in ("iteration", "pre_return", "post_return", "env_steps", "wall_time")}
                ordered.update({k: v for k, v in row.items() if k not in ordered})
                result.metrics.append(ordered)
                if metrics_file is not None:
                    metrics_file.write(json.dumps(ordered) + "\n")
            if bad is not None:
                if metrics_file is not None:
                    metrics_file.flush()
                good = checkpoint.available(out) if out is not None else []
                where = f"; the last good checkpoint is step {good[-1]}" if good else ""
                hint = f" (resume with: norml train --resume {out} --outer-lr SMALLER)" if good else ""
                raise NonFiniteError(
                    f"non-finite value in {bad[1]} at iteration {bad_iteration}: "
                    f"training stopped{where}{hint}"
                )
            if metrics_file is not None:
                metrics_file.flush()
                done = int(state.iteration)
                if (config.checkpoint_every > 0 and done % config.checkpoint_every == 0) or done == config.iterations:
                    checkpoint.save(out, state, config, keep=config.keep_checkpoints)
            result.state = state
            if on_chunk is not None:
                on_chunk(rows)
    finally:
        if metrics_file is not None:
            metrics_file.close()
    result.wall_seconds = time.perf_counter() - start
    return result
