"""Training: `train`, the one call that meta-trains one run or several in one compiled program.

The runs of a training lie on a leading axis of (hyperparameters, state): the seeds of a
multi-seed run, or trials that differ in their hyperparameters; one run is that axis with
length 1. Iterations run inside one jitted `fori_loop` per chunk (`iterations_per_call`), so
the host only wakes up to write metrics; the chunk length is a traced value, so a last,
shorter chunk reuses the same compiled program.

While `train` writes a run directory it holds it (`norml.run_dir.RunDir.held`: checked,
locked) and handles SIGTERM and SIGINT: the running chunk finishes, the iteration it reached
is checkpointed and `Preempted` is raised (see `StopRequest`).
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import overload

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from norml import parallel
from norml.config import TrainConfig
from norml.errors import ConfigError, NonFiniteError, Preempted, ProcessLost, ShardingError
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.run_dir import RunDir, RunDirError, available
from norml.training import checkpoint
from norml.training.loggers import make_loggers
from norml.training.profile import make_profiler
from norml.training.programs import init_states, make_chunk_runner, make_evaluator, run_state, shared_learner
from norml.training.session import StopRequest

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


@dataclass
class TrainResult:
    """What `train` gives for one config: its run directory (None in memory), the final
    TrainState, the metrics rows, and the compile and wall seconds."""

    out_dir: Path | None
    state: TrainState
    metrics: list[dict] = field(default_factory=list)
    compile_seconds: float = 0.0
    wall_seconds: float = 0.0

    def final(self, key: str, last: int = 50) -> float:
        """Mean of `key` over the last `last` iterations."""
        values = [m[key] for m in self.metrics[-last:]]
        return float(np.mean(values)) if values else float("nan")


def _boundaries(config: TrainConfig, done: int) -> int:
    """The end of the next chunk: chunks stop at every evaluation and checkpoint iteration."""
    end = min(done + config.iterations_per_call, config.iterations)
    for every in (config.eval_every, config.checkpoint_every, config.profile_every):
        if every > 0:
            end = min(end, (done // every + 1) * every)
    return end


class _RunLog:
    """One run's metrics (in memory and through its RunDir), cumulative counters and checkpoints."""

    def __init__(self, run: RunDir | None, index: int, config: TrainConfig, kept: list[dict]):
        self.run, self.index, self.config = run, index, config
        self.out = run.dirs[index] if run is not None else None
        self.metrics = list(kept)
        self.env_steps = kept[-1]["env_steps"] if kept else 0
        self.wall_offset = kept[-1]["wall_time"] if kept else 0.0
        self.loggers = make_loggers(self.out if run is not None and run.writer else None, config)

    def write(self, rows: list[dict], elapsed: float) -> None:
        written = []
        for row in rows:
            del row["parameters_finite"]
            row["env_steps_per_second"] = round(int(row["env_steps"]) / max(row["time_per_iteration"], 1e-12))
            self.env_steps += int(row["env_steps"])
            row["env_steps"] = self.env_steps
            row["wall_time"] = round(self.wall_offset + elapsed, 4)
            ordered = {k: row[k] for k in ("iteration", "pre_return", "post_return", "env_steps", "wall_time")}
            ordered.update({k: v for k, v in row.items() if k not in ordered})
            self.metrics.append(ordered)
            written.append(ordered)
            for logger in self.loggers:
                logger.log(ordered)
        if self.run is not None:
            self.run.append_metrics(self.index, written)  # appended and closed (so flushed) once per chunk

    saved: int | None = None  # the iteration of the last checkpoint this run wrote

    def checkpoint(self, state: TrainState, now: bool = False) -> None:
        """Checkpoint at checkpoint_every boundaries and the end, or `now` (once per iteration)."""
        run, done, c = self.run, int(state.iteration), self.config
        due = (c.checkpoint_every > 0 and done % c.checkpoint_every == 0) or done == c.iterations
        if run is not None and run.writer and (due or now) and self.saved != done:
            run.save_checkpoint(self.index, done, checkpoint.encode_checkpoint(state, c), keep=c.keep_checkpoints)
            self.saved = done

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def _resume_hint(run: RunDir | None) -> Path | None:
    """The directory to give `norml train --resume` (a multi-seed run's parent: seeds resume together)."""
    return run.path if run is not None else None


def _nonfinite_error(
    bad: tuple[int, str], iteration: int, run: RunDir | None, index: int, num_runs: int
) -> NonFiniteError:
    good = available(run.dirs[index]) if run is not None else []
    where = f"; the last good checkpoint is step {good[-1]}" if good else ""
    hint = f" (resume with: norml train --resume {_resume_hint(run)} --outer-lr SMALLER)" if good else ""
    which = f" (run {index})" if num_runs > 1 else ""
    if run is not None and run.seeds is not None:
        which = f" (seed {run.seeds[index]})"
    return NonFiniteError(
        f"non-finite value in {bad[1]} at iteration {iteration}{which}: training stopped{where}{hint}"
    )


def _process_lost(exc: Exception, run: RunDir | None) -> ProcessLost:
    """The error of a multi-process training whose collective failed: a peer is gone."""
    good = available(run.dirs[0]) if run is not None else []
    where = f"; the last checkpoint is step {good[-1]}" if good else "; no checkpoint was written yet"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return ProcessLost(
        f"process {jax.process_index()} of {jax.process_count()}: a collective failed, so another process of the "
        f"run has died or become unreachable ({first}){where}; restart every process with --resume {_resume_hint(run)}"
    )


def _chunk_rows(host: dict, done: int, end: int, seconds: float, num_runs: int) -> list[list[dict]]:
    """Host metric buffers [runs, chunk] -> one list of rows (dicts) per run, iterations done+1..end."""
    per_iteration = seconds / (end - done)
    return [
        [
            {
                **{k: v[run, i].item() for k, v in host.items()},
                "iteration": done + i + 1,
                "time_per_iteration": per_iteration,
            }
            for i in range(end - done)
        ]
        for run in range(num_runs)
    ]


def _train_chunks(
    learner: MetaLearner,
    state: TrainState,
    logs: list[_RunLog],
    on_chunk: Callable | None,
    stop: StopRequest,
    mesh: Mesh | None,
) -> tuple[TrainState, float, float]:
    """The loop over compiled chunks of every run in `state` (a leading runs axis, one `_RunLog`
    each); returns (final state, compile seconds, wall seconds).

    Each chunk's rows are checked (NonFiniteError at the first non-finite iteration, every run
    cut there), written, checkpointed and passed to `on_chunk` (one list of rows per run). Once
    `stop` has a signal (in any process of a multi-process run), the loop ends after the chunk:
    every run checkpoints the iteration reached and `Preempted` is raised (unless that was the
    last iteration).
    """
    config, run = logs[0].config, logs[0].run  # the host-only fields agree across runs (shared_learner)
    if mesh is not None and config.profile_every > 0:
        raise ShardingError("profile_every times one device's program: profile with --devices 1")
    num_runs = len(logs)
    runner = make_chunk_runner(learner, state, mesh)
    evaluate = make_evaluator(learner, num_runs, mesh) if config.eval_every > 0 else None
    profile = make_profiler(learner) if config.profile_every > 0 else None
    done = first = int(state.iteration[0])
    if mesh is not None:
        state = parallel.place(state, mesh, PartitionSpec(parallel.SEEDS))
    start = time.perf_counter()
    compile_seconds = 0.0
    while done < config.iterations:
        end = _boundaries(config, done)
        chunk_start = time.perf_counter()
        state, buffers = runner(state, end - done)
        host = parallel.to_host(buffers)  # waits for the chunk
        runs = _chunk_rows(host, done, end, time.perf_counter() - chunk_start, num_runs)
        first_chunk, done = done == first, end
        if profile is not None and done % config.profile_every == 0:
            timing = profile(run_state(state, 0))
            for rows in runs:
                rows[-1].update(timing)
        if evaluate is not None and (done % config.eval_every == 0 or done == config.iterations):
            for rows, result in zip(runs, evaluate(state, done), strict=True):
                rows[-1].update(result)  # the held-out returns of the parameters after `done` iterations
        host_state = state if mesh is None else jax.tree_util.tree_map(jnp.asarray, parallel.to_host(state))
        if first_chunk:
            compile_seconds = time.perf_counter() - chunk_start  # the first call compiles (and runs one chunk)
        elapsed = time.perf_counter() - start
        bads = [_first_nonfinite(rows) for rows in runs]
        cut = min((b[0] for b in bads if b is not None), default=None)
        for rows, log in zip(runs, logs, strict=True):
            log.write(rows if cut is None else rows[:cut], elapsed)  # runs stay aligned
        if cut is not None:
            i, bad = next((i, b) for i, b in enumerate(bads) if b is not None and b[0] == cut)
            raise _nonfinite_error(bad, runs[i][cut]["iteration"], run, i, num_runs)
        for i, log in enumerate(logs):
            log.checkpoint(run_state(host_state, i))
        if on_chunk is not None:
            on_chunk(runs)
        stopping = parallel.any_process(stop.signum is not None)  # all stop together
        if stopping and done < config.iterations:
            for i, log in enumerate(logs):
                log.checkpoint(run_state(host_state, i), now=True)
            raise Preempted(int(stop.signum or signal.SIGTERM), done, _resume_hint(run))
    state = state if mesh is None else jax.tree_util.tree_map(jnp.asarray, parallel.to_host(state))
    return state, compile_seconds, time.perf_counter() - start


def _mesh(config: TrainConfig, num_runs: int, devices: int | None) -> Mesh | None:
    """The device mesh of a training, checked before any run directory is touched."""
    eval_tasks = config.eval_tasks if config.eval_every > 0 else 0
    return parallel.make_mesh(num_runs, config.num_tasks, eval_tasks, devices)


def _initial_states(learner: MetaLearner, configs: list[TrainConfig], run: RunDir | None):
    """(states[runs], kept metrics rows per run): a resumed run's checkpoints and rows up to them,
    or fresh states (and no rows) from each config's seed and hyperparameters."""
    if run is None or not run.resume:
        if run is not None:
            run.start(configs)
        hypers = [Hyperparams.from_config(c) for c in configs]
        return init_states(learner, hypers, [c.seed for c in configs]), [[] for _ in configs]
    states, kept = [], []
    for index, config in enumerate(configs):
        state, _ = checkpoint.load(run.checkpoint_to_resume(index), config)
        states.append(state)
        kept.append(run.resumed_metrics(index, config, int(state.iteration)))
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states), kept


def _run_dir_of(
    run: RunDir | str | Path | None, configs: list[TrainConfig], several: bool, force: bool, resume: bool
) -> RunDir | None:
    if isinstance(run, RunDir):
        if force or resume:
            raise RunDirError("force and resume are the RunDir's own: pass them to RunDir, not to train")
        made = run
    elif run is None:
        if resume:
            raise RunDirError("resume needs the run directory")
        return None
    else:
        made = RunDir(run, [c.seed for c in configs] if several else None, force=force, resume=resume)
    if len(made.dirs) != len(configs):
        raise RunDirError(f"{len(configs)} configs for the {len(made.dirs)} run directories of {str(made.path)!r}")
    if made.seeds is not None and made.seeds != [c.seed for c in configs]:
        raise RunDirError(f"the seeds of {str(made.path)!r} are {made.seeds}, the configs' {[c.seed for c in configs]}")
    return made


@overload
def train(
    configs: TrainConfig,
    run: RunDir | str | Path | None = None,
    *,
    force: bool = False,
    resume: bool = False,
    on_chunk: Callable | None = None,
    devices: int | None = None,
) -> TrainResult: ...


@overload
def train(
    configs: Sequence[TrainConfig],
    run: RunDir | str | Path | None = None,
    *,
    force: bool = False,
    resume: bool = False,
    on_chunk: Callable | None = None,
    devices: int | None = None,
) -> list[TrainResult]: ...


def train(
    configs: TrainConfig | Sequence[TrainConfig],
    run: RunDir | str | Path | None = None,
    *,
    force: bool = False,
    resume: bool = False,
    on_chunk: Callable | None = None,
    devices: int | None = None,
) -> TrainResult | list[TrainResult]:
    """Train `configs` in one compiled program; the TrainResult of a config, a list for a list.

    A list of configs is a leading runs axis of the program: its configs may differ in seed and
    hyperparameters only (ConfigError otherwise). `run`: a RunDir, or a path (DIR itself for one
    config, DIR/seed_<s>/ per config of a list, with `force` and `resume` as RunDir takes them),
    or None to keep everything in memory. Each run directory gets config.json, metrics.jsonl and
    checkpoints. A resumed run continues from its latest checkpoint (seeds from their newest
    common one): metrics rows after it are dropped and redone, so the result equals an
    uninterrupted run's.

    With a run directory, it is locked for the training (RunDirError if another training holds
    it), and SIGTERM or SIGINT stop it after the running chunk with a checkpoint of the
    iteration reached: `Preempted` (from norml.errors) is raised, and a resume goes on exactly.

    `on_chunk(rows)`: after every compiled chunk, that chunk's metric rows (with a list of
    configs: one list of rows per config). `devices`: how many of `jax.devices()` to shard over
    (None: all; see norml.parallel); results equal one device's to float32 rounding. With
    several processes, process 0 alone writes the run directory and calls `on_chunk`.
    """
    several = not isinstance(configs, TrainConfig)
    config_list: list[TrainConfig] = [configs] if isinstance(configs, TrainConfig) else list(configs)
    if not config_list:
        raise ConfigError("train needs at least one config")
    learner = shared_learner(config_list)
    run_dir = _run_dir_of(run, config_list, several, force, resume)
    mesh = _mesh(config_list[0], len(config_list), devices)
    writer = parallel.is_writer()
    held = run_dir.held(writer) if run_dir is not None else contextlib.nullcontext()
    with held, StopRequest(active=run_dir is not None) as stop:
        if run_dir is not None and run_dir.resume and run_dir.seeds is not None:
            parallel.barrier("norml-seeds-aligned")  # the other processes read the aligned checkpoints
        states, kept = _initial_states(learner, config_list, run_dir)
        logs = [_RunLog(run_dir, i, c, rows) for i, (c, rows) in enumerate(zip(config_list, kept, strict=True))]
        report = None
        if on_chunk is not None and writer:
            report = on_chunk if several else (lambda runs: on_chunk(runs[0]))
        try:
            state, compile_seconds, wall = _train_chunks(learner, states, logs, report, stop, mesh)
        except jax.errors.JaxRuntimeError as exc:
            if not parallel.multi_process():
                raise
            raise _process_lost(exc, run_dir) from exc
        finally:
            for log in logs:
                log.close()
    results = [
        TrainResult(log.out, run_state(state, i), log.metrics, compile_seconds, wall) for i, log in enumerate(logs)
    ]
    return results if several else results[0]
