"""The training loop: compiled chunks of meta-iterations, metrics and the run directory.

Iterations run inside one jitted `fori_loop` per chunk (`iterations_per_call`), so the host
only wakes up to write metrics; the chunk length is a traced value, so a last, shorter chunk
reuses the same compiled program.

While `train`/`train_seeds` write a run directory they hold its lock (`norml.run_dir.locked`)
and handle SIGTERM and SIGINT: the running chunk finishes, the iteration it reached is
checkpointed and `Preempted` is raised (see `StopRequest`).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from norml import parallel, run_dir
from norml.config import TrainConfig
from norml.errors import NonFiniteError, Preempted, ProcessLost, ShardingError
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.run_dir import RunDirError, seed_dir
from norml.training import checkpoint
from norml.training.loggers import make_loggers
from norml.training.profile import make_profiler
from norml.training.programs import init_states, make_chunk_runner, make_evaluator, seed_state
from norml.training.session import StopRequest, session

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
    out_dir: Path | None
    state: TrainState
    metrics: list[dict] = field(default_factory=list)
    compile_seconds: float = 0.0
    wall_seconds: float = 0.0

    def final(self, key: str, last: int = 50) -> float:
        """Mean of `key` over the last `last` iterations."""
        values = [m[key] for m in self.metrics[-last:]]
        return float(np.mean(values)) if values else float("nan")


def prepare_run_dir(out_dir: str | Path, force: bool) -> Path:
    """The directory for a new run (see `norml.run_dir.prepare`)."""
    return run_dir.prepare(out_dir, force)


def write_run_metadata(out: Path, config: TrainConfig) -> None:
    """DIR/config.json: the resolved config and the versions it ran with (replaced atomically)."""
    run_dir.write_config(out, config)


def _boundaries(config: TrainConfig, done: int) -> int:
    """The end of the next chunk: chunks stop at every evaluation and checkpoint iteration."""
    end = min(done + config.iterations_per_call, config.iterations)
    for every in (config.eval_every, config.checkpoint_every, config.profile_every):
        if every > 0:
            end = min(end, (done // every + 1) * every)
    return end


def iterate_training(
    config: TrainConfig, state: TrainState | None = None, mesh: Mesh | None = None
) -> Iterator[tuple[TrainState, list[list[dict]], float]]:
    """Yields (state, rows of the chunk per seed, seconds of the chunk) chunk by chunk.

    `state` carries a leading seed axis (one entry per seed); None starts config.seed alone.
    One program trains all seeds. With `mesh` (norml.parallel.make_mesh) the program runs
    sharded over its devices, and the yielded state is a whole host copy, in every process.
    """
    learner = MetaLearner.from_config(config)
    if state is None:
        state = init_states(learner, Hyperparams.from_config(config), [config.seed])
    num_seeds = int(state.iteration.shape[0])
    if mesh is not None and config.profile_every > 0:
        raise ShardingError("profile_every times one device's program: profile with --devices 1")
    runner = make_chunk_runner(learner, state, mesh)
    evaluate = make_evaluator(learner, num_seeds, mesh) if config.eval_every > 0 else None
    profile = make_profiler(learner) if config.profile_every > 0 else None
    done = int(state.iteration[0])
    if mesh is not None:
        state = parallel.place(state, mesh, PartitionSpec(parallel.SEEDS))
    while done < config.iterations:
        end = _boundaries(config, done)
        start = time.perf_counter()
        state, buffers = runner(state, end - done)
        host = parallel.to_host(buffers)
        per_iteration = (time.perf_counter() - start) / (end - done)
        runs = []
        for seed_index in range(num_seeds):
            rows = [{k: v[i, seed_index].item() for k, v in host.items()} for i in range(end - done)]
            for i, row in enumerate(rows):
                row["iteration"] = done + i + 1
                row["time_per_iteration"] = per_iteration
            runs.append(rows)
        done = end
        if profile is not None and done % config.profile_every == 0:
            timing = profile(seed_state(state, 0))
            for rows in runs:
                rows[-1].update(timing)
        if evaluate is not None and (done % config.eval_every == 0 or done == config.iterations):
            for rows, result in zip(runs, evaluate(state, done), strict=True):
                rows[-1].update(result)  # the held-out returns of the parameters after `done` iterations
        yield (
            (state if mesh is None else jax.tree_util.tree_map(jnp.asarray, parallel.to_host(state))),
            runs,
            (time.perf_counter() - start),
        )


class _RunLog:
    """One run directory's metrics.jsonl, cumulative counters and checkpoints (or memory only)."""

    def __init__(self, out: Path | None, config: TrainConfig, kept: list[dict], append: bool):
        self.out, self.config = out, config
        self.metrics = list(kept)
        self.env_steps = kept[-1]["env_steps"] if kept else 0
        self.wall_offset = kept[-1]["wall_time"] if kept else 0.0
        if out is not None and not append:
            run_dir.start_metrics(out)
        self.loggers = make_loggers(out, config)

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
        if self.out is not None:
            run_dir.append_metrics(self.out, written)  # appended and closed (so flushed) once per chunk

    saved: int | None = None  # the iteration of the last checkpoint this run wrote

    def checkpoint(self, state: TrainState, now: bool = False) -> None:
        """Checkpoint at checkpoint_every boundaries and the end, or `now` (once per iteration)."""
        done, c = int(state.iteration), self.config
        due = (c.checkpoint_every > 0 and done % c.checkpoint_every == 0) or done == c.iterations
        if self.out is not None and (due or now) and self.saved != done:
            checkpoint.save(self.out, state, c, keep=c.keep_checkpoints)
            self.saved = done

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def _open_run(
    out: Path | None, config: TrainConfig, force: bool, resume: bool, writer: bool = True
) -> tuple[TrainState | None, list[dict]]:
    """Prepare a run directory; on resume, its checkpointed state and the metrics rows up to it.

    Not the `writer` (another process of a multi-process run writes): only read.
    """
    if not resume:
        if out is not None and writer:
            prepare_run_dir(out, force)
            write_run_metadata(out, config)
        return None, []
    if out is None:
        raise RunDirError("resume needs the run directory")
    state, _ = checkpoint.load(run_dir.checkpoint_dir(out), config)
    kept = run_dir.metrics_for_resume(out, int(state.iteration), cut=writer)
    if writer:
        write_run_metadata(out, config)  # overrides given on resume are recorded
    return state, kept


def _nonfinite_error(bad: tuple[int, str], iteration: int, out: Path | None, seed: int | None) -> NonFiniteError:
    good = run_dir.available(out) if out is not None else []
    where = f"; the last good checkpoint is step {good[-1]}" if good else ""
    resume_dir = out.parent if seed is not None and out is not None else out  # seeds resume together
    hint = f" (resume with: norml train --resume {resume_dir} --outer-lr SMALLER)" if good else ""
    which = f" (seed {seed})" if seed is not None else ""
    return NonFiniteError(
        f"non-finite value in {bad[1]} at iteration {iteration}{which}: training stopped{where}{hint}"
    )


def _run(
    configs: list[TrainConfig],
    outs: list[Path | None],
    states,
    logs: list[_RunLog],
    several: bool,
    on_chunk,
    stop: StopRequest | None = None,
    mesh: Mesh | None = None,
):
    """The loop over compiled chunks; returns (final state, compile seconds, wall seconds).

    `several`: a `train_seeds` run (errors name the seed; `on_chunk` gets every seed's rows).
    Once `stop` has a signal (in any process of a multi-process run), the loop ends after the
    chunk: every run checkpoints the iteration reached and `Preempted` is raised (unless that
    was the last iteration).
    """
    start = time.perf_counter()
    compile_seconds = 0.0
    state = states
    try:
        for chunk_index, (state, runs, seconds) in enumerate(iterate_training(configs[0], states, mesh)):
            if chunk_index == 0:
                compile_seconds = seconds  # the first call compiles (and runs one chunk)
            elapsed = time.perf_counter() - start
            bads = [_first_nonfinite(rows) for rows in runs]
            cut = min((b[0] for b in bads if b is not None), default=None)
            for rows, log in zip(runs, logs, strict=True):
                log.write(rows if cut is None else rows[:cut], elapsed)  # seeds stay aligned
            if cut is not None:
                i, bad = next((i, b) for i, b in enumerate(bads) if b is not None and b[0] == cut)
                raise _nonfinite_error(bad, runs[i][cut]["iteration"], outs[i], configs[i].seed if several else None)
            for i, log in enumerate(logs):
                log.checkpoint(seed_state(state, i))
            if on_chunk is not None:
                on_chunk(runs if several else runs[0])
            done = int(state.iteration[0])
            stopping = parallel.any_process(stop is not None and stop.signum is not None)  # all stop together
            if stopping and done < configs[0].iterations:
                for i, log in enumerate(logs):
                    log.checkpoint(seed_state(state, i), now=True)
                resume_dir = outs[0].parent if several and outs[0] is not None else outs[0]  # seeds resume together
                signum = stop.signum if stop is not None and stop.signum is not None else signal.SIGTERM
                raise Preempted(int(signum), done, resume_dir)
    except jax.errors.JaxRuntimeError as exc:
        if not parallel.multi_process():
            raise
        raise _process_lost(exc, outs, several) from exc
    finally:
        for log in logs:
            log.close()
    return state, compile_seconds, time.perf_counter() - start


def _process_lost(exc: Exception, outs: list[Path | None], several: bool) -> ProcessLost:
    """The error of a multi-process training whose collective failed: a peer is gone."""
    out = outs[0]
    good = run_dir.available(out) if out is not None else []
    where = f"; the last checkpoint is step {good[-1]}" if good else "; no checkpoint was written yet"
    resume_dir = out.parent if several and out is not None else out
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return ProcessLost(
        f"process {jax.process_index()} of {jax.process_count()}: a collective failed, so another process of the "
        f"run has died or become unreachable ({first}){where}; restart every process with --resume {resume_dir}"
    )


def _train(
    configs: list[TrainConfig],
    outs: list[Path | None],
    force: bool,
    resume: bool,
    on_chunk,
    several: bool,
    stop: StopRequest | None = None,
    mesh: Mesh | None = None,
) -> list[TrainResult]:
    """Train the runs `configs` (which differ in their seed only) in one vmapped program.

    Over `mesh` (norml.parallel); with several processes, process 0 alone writes the run
    directories and calls `on_chunk`.
    """
    writer = parallel.is_writer()
    opened = [_open_run(o, c, force, resume, writer) for o, c in zip(outs, configs, strict=True)]
    if resume:
        states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s for s, _ in opened])
    else:
        learner, hyper = MetaLearner.from_config(configs[0]), Hyperparams.from_config(configs[0])
        states = init_states(learner, hyper, [c.seed for c in configs])
    logs = [
        _RunLog(o if writer else None, c, kept, append=resume)
        for o, c, (_, kept) in zip(outs, configs, opened, strict=True)
    ]
    on_chunk = on_chunk if writer else None
    state, compile_seconds, wall = _run(configs, outs, states, logs, several, on_chunk, stop, mesh)
    return [
        TrainResult(o, seed_state(state, i), log.metrics, compile_seconds, wall)
        for i, (o, log) in enumerate(zip(outs, logs, strict=True))
    ]


def _mesh(config: TrainConfig, num_seeds: int, devices: int | None) -> Mesh | None:
    """The device mesh of a training, checked before any run directory is touched."""
    eval_tasks = config.eval_tasks if config.eval_every > 0 else 0
    return parallel.make_mesh(num_seeds, config.num_tasks, eval_tasks, devices)


def train(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[dict]], None] | None = None,
    resume: bool = False,
    devices: int | None = None,
) -> TrainResult:
    """Train `config`; with `out_dir`, write config.json, metrics.jsonl and checkpoints there.

    With `resume`, continue the run in `out_dir` from its latest checkpoint: metrics rows after
    the checkpoint are dropped and redone, so the result equals an uninterrupted run's. The
    one-seed case of `train_seeds`, with the run directory `out_dir` itself.

    With `out_dir`, the directory is locked for the training (RunDirError if another training
    holds it), and SIGTERM or SIGINT stop it after the running chunk with a checkpoint of the
    iteration reached: `Preempted` (from norml.errors) is raised, and a resume goes on exactly.

    `devices`: how many of `jax.devices()` to shard the tasks over (None: all; see
    norml.parallel); results equal one device's to float32 rounding.
    """
    out = Path(out_dir) if out_dir is not None else None
    mesh = _mesh(config, 1, devices)
    with session([out], force, resume, lock=parallel.is_writer()) as stop:
        return _train([config], [out], force, resume, on_chunk, several=False, stop=stop, mesh=mesh)[0]


def train_seeds(
    config: TrainConfig,
    seeds: list[int],
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[list[dict]]], None] | None = None,
    resume: bool = False,
    devices: int | None = None,
) -> list[TrainResult]:
    """Train `config` for every seed in one compiled program (the iteration vmapped over seeds).

    Each seed is an ordinary run directory `out_dir/seed_<s>/` (config.json with that seed,
    metrics.jsonl, checkpoints), so every other command reads it as a single run. Seeds resume
    together, from their latest common checkpoint iteration. Locks and signals as in `train`
    (every seed directory locked; on SIGTERM or SIGINT every seed checkpoints the same iteration).
    """
    if len(set(seeds)) != len(seeds) or not seeds:
        raise RunDirError(f"seeds must be distinct and at least one, got {seeds}")
    configs = [config.replace(seed=s) for s in seeds]
    outs = [seed_dir(out_dir, s) if out_dir is not None else None for s in seeds]
    if resume and out_dir is None:
        raise RunDirError(f"no checkpoint iteration common to all seeds under {str(out_dir)!r}")
    writer, mesh = parallel.is_writer(), _mesh(config, len(seeds), devices)
    with session(outs, force, resume, lock=writer) as stop:
        if resume and writer:  # every seed points at their common step, so each resumes from the same iteration
            run_dir.align_seeds(out_dir, seeds)  # type: ignore[arg-type]
        parallel.barrier("norml-seeds-aligned")  # the other processes read the aligned checkpoints
        return _train(configs, outs, force, resume, on_chunk, several=True, stop=stop, mesh=mesh)


def train_runs(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    seeds: list[int] | None = None,
    force: bool = False,
    resume: bool = False,
    on_chunk: Callable | None = None,
    devices: int | None = None,
) -> TrainResult | list[TrainResult]:
    """`train` for one run, or `train_seeds` (one result per seed) when `seeds` is given."""
    if seeds is None:
        return train(config, out_dir, force=force, on_chunk=on_chunk, resume=resume, devices=devices)
    return train_seeds(config, list(seeds), out_dir, force=force, on_chunk=on_chunk, resume=resume, devices=devices)
