"""The training loop: compiled chunks of meta-iterations, metrics and the run directory.

Iterations run inside one jitted `fori_loop` per chunk (`iterations_per_call`), so the host
only wakes up to write metrics; the chunk length is a traced value, so a last, shorter chunk
reuses the same compiled program.

While `train`/`train_seeds` write a run directory they hold its lock (`norml.run_dir.locked`)
and handle SIGTERM and SIGINT: the running chunk finishes, the iteration it reached is
checkpointed and `Preempted` is raised (see `_StopRequest`).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from norml import run_dir
from norml.config import TrainConfig
from norml.errors import NonFiniteError, Preempted
from norml.learner import MetaLearner, TrainState

# the run directory's names, importable from here as before
from norml.run_dir import RECORDED_PACKAGES as RECORDED_PACKAGES
from norml.run_dir import RunDirError as RunDirError
from norml.run_dir import package_versions as package_versions
from norml.run_dir import run_metadata as run_metadata
from norml.run_dir import seed_dir as seed_dir
from norml.statistics import per_task_mean_and_ci
from norml.training import checkpoint
from norml.training.loggers import make_loggers
from norml.training.profile import make_profiler

# On CPU, LLVM's -O1 compiles this program ~25 % faster than the default -O2 and runs it as fast.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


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


def make_chunk_runner(learner: MetaLearner, state: TrainState) -> Callable[[TrainState, int], tuple]:
    """A jitted (state, n) -> (state, metrics[chunk, seed]) running n <= chunk iterations.

    `state` carries a leading seed axis and every iteration is vmapped over it: one run is the
    one-seed case, several seeds train in one compiled program. One seed loops over the squeezed
    state (see `over_seeds`), so its program is the plain, unbatched one.
    """
    chunk = learner.config.iterations_per_call
    if int(state.iteration.shape[0]) > 1:
        return jax.jit(_chunk_loop(jax.vmap(learner.iteration), state, chunk), compiler_options=_compiler_options())
    loop = _chunk_loop(learner.iteration, _seed_state(state, 0), chunk)

    def run(state, n):
        state, buffers = loop(_seed_state(state, 0), n)
        return jax.tree_util.tree_map(lambda x: x[None], state), jax.tree_util.tree_map(lambda b: b[:, None], buffers)

    return jax.jit(run, compiler_options=_compiler_options())


def _chunk_loop(step: Callable, state: TrainState, chunk: int) -> Callable[[TrainState, int], tuple]:
    """(state, n) -> (state, metrics[chunk, ...]): `step` n times in a fori_loop, metrics buffered."""
    metric_shapes = jax.eval_shape(step, state)[1]

    def run(state, n):
        buffers = jax.tree_util.tree_map(lambda s: jnp.zeros((chunk, *s.shape), s.dtype), metric_shapes)

        def body(i, carry):
            state, buffers = carry
            state, metrics = step(state)
            return state, jax.tree_util.tree_map(lambda b, m: b.at[i].set(m), buffers, metrics)

        return jax.lax.fori_loop(0, n, body, (state, buffers))

    return run


def over_seeds(fn: Callable, num_seeds: int, in_axes: tuple | int = 0) -> Callable:
    """`fn` mapped over a leading seed axis of its (in_axes-0) arguments and of its outputs.

    One seed runs `fn` itself on the squeezed arguments: XLA compiles a batch of one
    differently (other rounding), and a one-seed run must give the bits of a plain run.
    """
    if num_seeds > 1:
        return jax.vmap(fn, in_axes=in_axes)

    def single(*args):
        axes = in_axes if isinstance(in_axes, tuple) else (in_axes,) * len(args)
        squeezed = [
            a if axis is None else jax.tree_util.tree_map(lambda x: x[0], a) for a, axis in zip(args, axes, strict=True)
        ]
        return jax.tree_util.tree_map(lambda x: x[None], fn(*squeezed))

    return single


def _compiler_options() -> dict | None:
    return COMPILER_OPTIONS if jax.default_backend() == "cpu" else None


def prepare_run_dir(out_dir: str | Path, force: bool) -> Path:
    """The directory for a new run (see `norml.run_dir.prepare`)."""
    return run_dir.prepare(out_dir, force)


def write_run_metadata(out: Path, config: TrainConfig) -> None:
    """DIR/config.json: the resolved config and the versions it ran with (replaced atomically)."""
    run_dir.write_config(out, config)


EVAL_SEED = 1_000_003  # evaluation draws its own randomness: it never shifts training's RNG


def _boundaries(config: TrainConfig, done: int) -> int:
    """The end of the next chunk: chunks stop at every evaluation and checkpoint iteration."""
    end = min(done + config.iterations_per_call, config.iterations)
    for every in (config.eval_every, config.checkpoint_every, config.profile_every):
        if every > 0:
            end = min(end, (done // every + 1) * every)
    return end


def make_evaluator(learner: MetaLearner, num_seeds: int = 1) -> Callable[[TrainState], list[dict]]:
    """A jitted held-out evaluation: mean returns and 95 % CI half-widths before/after adaptation.

    Takes a state with a leading seed axis; returns one dict per seed (every seed sees the same tasks).
    """
    tasks = learner.env.heldout_tasks(learner.config.eval_tasks)

    def evaluate_params(params, key):
        return learner.evaluate(params, tasks, key)

    run = jax.jit(over_seeds(evaluate_params, num_seeds, in_axes=(0, None)), compiler_options=_compiler_options())

    def evaluate(state: TrainState) -> list[dict]:
        iteration = int(state.iteration[0])
        out = jax.device_get(run(state.params, jax.random.fold_in(jax.random.key(EVAL_SEED), iteration)))
        per_seed = [{k: v[i] for k, v in out.items()} for i in range(len(out["pre_returns"]))]
        results = []
        for o in per_seed:
            pre, pre_hw = per_task_mean_and_ci(o["pre_returns"])  # [tasks, episodes]: CI over task means
            post, post_hw = per_task_mean_and_ci(o["post_returns"])
            results.append(
                {
                    "eval_pre_return": pre,
                    "eval_pre_return_ci95": pre_hw,
                    "eval_post_return": post,
                    "eval_post_return_ci95": post_hw,
                }
            )
        return results

    return evaluate


def init_states(learner: MetaLearner, seeds: list[int]) -> TrainState:
    """The initial states of `seeds`, stacked on a leading seed axis (one compile, not ~100 eager ops)."""
    return jax.jit(over_seeds(learner.init, len(seeds)))(jnp.stack([jax.random.key(s) for s in seeds]))


def iterate_training(
    config: TrainConfig, state: TrainState | None = None
) -> Iterator[tuple[TrainState, list[list[dict]], float]]:
    """Yields (state, rows of the chunk per seed, seconds of the chunk) chunk by chunk.

    `state` carries a leading seed axis (one entry per seed); None starts config.seed alone.
    One program trains all seeds.
    """
    learner = MetaLearner.from_config(config)
    if state is None:
        state = init_states(learner, [config.seed])
    num_seeds = int(state.iteration.shape[0])
    runner = make_chunk_runner(learner, state)
    evaluate = make_evaluator(learner, num_seeds) if config.eval_every > 0 else None
    profile = make_profiler(learner) if config.profile_every > 0 else None
    done = int(state.iteration[0])
    while done < config.iterations:
        end = _boundaries(config, done)
        start = time.perf_counter()
        state, buffers = runner(state, end - done)
        host = jax.device_get(buffers)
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
            timing = profile(_seed_state(state, 0))
            for rows in runs:
                rows[-1].update(timing)
        if evaluate is not None and (done % config.eval_every == 0 or done == config.iterations):
            for rows, result in zip(runs, evaluate(state), strict=True):
                rows[-1].update(result)  # the held-out returns of the parameters after `done` iterations
        yield state, runs, time.perf_counter() - start


def _seed_state(state: TrainState, index: int) -> TrainState:
    """Seed `index` of a state whose leaves have a leading seeds axis."""
    return jax.tree_util.tree_map(lambda a: a[index], state)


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


def _open_run(out: Path | None, config: TrainConfig, force: bool, resume: bool) -> tuple[TrainState | None, list[dict]]:
    """Prepare a run directory; on resume, its checkpointed state and the metrics rows up to it."""
    if not resume:
        if out is not None:
            prepare_run_dir(out, force)
            write_run_metadata(out, config)
        return None, []
    if out is None:
        raise RunDirError("resume needs the run directory")
    state, _ = checkpoint.load(run_dir.latest_dir(out), config)
    kept = run_dir.metrics_for_resume(out, int(state.iteration))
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


class _StopRequest:
    """SIGTERM and SIGINT handlers for the `with` block (installed from the main thread only).

    The first signal only records itself (`signum`), for the loop to stop after its chunk; it
    also puts back the handlers there were before, so that a second one aborts at once as it
    would have without norml: SIGTERM's default ends the process, Ctrl-C raises KeyboardInterrupt
    (the last checkpoint written stays current). A signal ignored before (SIG_IGN) stays ignored.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self, active: bool = True):
        self.signum: int | None = None
        self._active = active and threading.current_thread() is threading.main_thread()
        self._previous: dict[int, object] = {}

    def __enter__(self) -> _StopRequest:
        if self._active:
            for signum in self.SIGNALS:
                previous = signal.getsignal(signum)
                if previous is not signal.SIG_IGN:
                    self._previous[signum] = previous
                    signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame) -> None:
        self.signum = signum
        self._restore()

    def _restore(self) -> None:
        previous, self._previous = self._previous, {}
        for signum, handler in previous.items():  # None: a handler not set from Python, so the default
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)  # type: ignore[arg-type]

    def __exit__(self, *exc) -> None:
        self._restore()


@contextlib.contextmanager
def _session(outs: list[Path | None], force: bool, resume: bool) -> Iterator[_StopRequest]:
    """The run directories' locks and the stop request, held for a training's duration.

    A new run's directory is checked (`run_dir.prepare`) before it is locked.
    """
    with contextlib.ExitStack() as stack:
        for out in outs:
            if out is not None:
                if not resume:
                    prepare_run_dir(out, force)
                stack.enter_context(run_dir.locked(out, create=not resume))
        yield stack.enter_context(_StopRequest(active=any(o is not None for o in outs)))


def _run(
    configs: list[TrainConfig],
    outs: list[Path | None],
    states,
    logs: list[_RunLog],
    several: bool,
    on_chunk,
    stop: _StopRequest | None = None,
):
    """The loop over compiled chunks; returns (final state, compile seconds, wall seconds).

    `several`: a `train_seeds` run (errors name the seed; `on_chunk` gets every seed's rows).
    Once `stop` has a signal, the loop ends after the chunk: every run checkpoints the iteration
    reached and `Preempted` is raised (unless that was the last iteration).
    """
    start = time.perf_counter()
    compile_seconds = 0.0
    state = states
    try:
        for chunk_index, (state, runs, seconds) in enumerate(iterate_training(configs[0], states)):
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
                log.checkpoint(_seed_state(state, i))
            if on_chunk is not None:
                on_chunk(runs if several else runs[0])
            done = int(state.iteration[0])
            if stop is not None and stop.signum is not None and done < configs[0].iterations:
                for i, log in enumerate(logs):
                    log.checkpoint(_seed_state(state, i), now=True)
                resume_dir = outs[0].parent if several and outs[0] is not None else outs[0]  # seeds resume together
                raise Preempted(stop.signum, done, resume_dir)
    finally:
        for log in logs:
            log.close()
    return state, compile_seconds, time.perf_counter() - start


def _train(
    configs: list[TrainConfig],
    outs: list[Path | None],
    force: bool,
    resume: bool,
    on_chunk,
    several: bool,
    stop: _StopRequest | None = None,
) -> list[TrainResult]:
    """Train the runs `configs` (which differ in their seed only) in one vmapped program."""
    opened = [_open_run(o, c, force, resume) for o, c in zip(outs, configs, strict=True)]
    if resume:
        states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s for s, _ in opened])
    else:
        states = init_states(MetaLearner.from_config(configs[0]), [c.seed for c in configs])
    logs = [_RunLog(o, c, kept, append=resume) for o, c, (_, kept) in zip(outs, configs, opened, strict=True)]
    state, compile_seconds, wall = _run(configs, outs, states, logs, several, on_chunk, stop)
    return [
        TrainResult(o, _seed_state(state, i), log.metrics, compile_seconds, wall)
        for i, (o, log) in enumerate(zip(outs, logs, strict=True))
    ]


def train(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[dict]], None] | None = None,
    resume: bool = False,
) -> TrainResult:
    """Train `config`; with `out_dir`, write config.json, metrics.jsonl and checkpoints there.

    With `resume`, continue the run in `out_dir` from its latest checkpoint: metrics rows after
    the checkpoint are dropped and redone, so the result equals an uninterrupted run's. The
    one-seed case of `train_seeds`, with the run directory `out_dir` itself.

    With `out_dir`, the directory is locked for the training (RunDirError if another training
    holds it), and SIGTERM or SIGINT stop it after the running chunk with a checkpoint of the
    iteration reached: `Preempted` (from norml.errors) is raised, and a resume goes on exactly.
    """
    out = Path(out_dir) if out_dir is not None else None
    with _session([out], force, resume) as stop:
        return _train([config], [out], force, resume, on_chunk, several=False, stop=stop)[0]


def train_seeds(
    config: TrainConfig,
    seeds: list[int],
    out_dir: str | Path | None = None,
    force: bool = False,
    on_chunk: Callable[[list[list[dict]]], None] | None = None,
    resume: bool = False,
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
    with _session(outs, force, resume) as stop:
        if resume:  # every seed points at their common step, so each resumes from the same iteration
            run_dir.align_seeds(out_dir, seeds)  # type: ignore[arg-type]
        return _train(configs, outs, force, resume, on_chunk, several=True, stop=stop)


def train_runs(
    config: TrainConfig,
    out_dir: str | Path | None = None,
    seeds: list[int] | None = None,
    force: bool = False,
    resume: bool = False,
    on_chunk: Callable | None = None,
) -> TrainResult | list[TrainResult]:
    """`train` for one run, or `train_seeds` (one result per seed) when `seeds` is given."""
    if seeds is None:
        return train(config, out_dir, force=force, on_chunk=on_chunk, resume=resume)
    return train_seeds(config, list(seeds), out_dir, force=force, on_chunk=on_chunk, resume=resume)
