"""The compiled programs of a training: chunks of meta-iterations, held-out evaluation, init.

Every program takes states with a leading runs axis: the seeds of a multi-seed run, or trials
that differ in their hyperparameters (a TrainState's traced `hyperparams`), or both. Without a
mesh it runs on one device: `over_runs` maps the program over that axis (one run as the plain,
unbatched program). With a mesh (norml.parallel) it is a `shard_map` over the (seeds, tasks)
axes: each device runs its runs' iterations on its slice of the tasks, the learner averages
over the task axis, and the metrics come back whole.

The training loop's calls into the learner (`init`, `iteration`, and the held-out evaluation
through norml.evaluation) are all in this module;
checkpoint.py (restoring a state) and profile.py (timing the phases) make their own.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from norml import parallel
from norml.config import TrainConfig
from norml.errors import ConfigError
from norml.evaluation import EVAL_SEED, heldout_evaluation, heldout_key
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.parallel import SEEDS, TASKS
from norml.statistics import per_task_mean_and_ci

# On CPU, LLVM's -O1 compiles this program ~25 % faster than the default -O2 and runs it as fast.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}

tree_map = jax.tree_util.tree_map


def compiler_options() -> dict | None:
    """XLA compiler options for the training and evaluation programs: COMPILER_OPTIONS on CPU, None elsewhere.

    An optimization level set in the environment's XLA_FLAGS (`--xla_backend_optimization_level=0`
    compiles faster and runs slower) applies instead: None then.
    """
    if jax.default_backend() != "cpu" or "--xla_backend_optimization_level" in os.environ.get("XLA_FLAGS", ""):
        return None
    return COMPILER_OPTIONS


def run_state(state: TrainState, index: int) -> TrainState:
    """Run `index` of a state whose leaves have a leading runs axis."""
    return tree_map(lambda a: a[index], state)


def over_runs(fn: Callable, num_runs: int, in_axes: tuple | int = 0) -> Callable:
    """`fn` mapped over a leading runs axis of its (in_axes-0) arguments and of its outputs.

    One run runs `fn` itself on the squeezed arguments: XLA compiles a batch of one
    differently (other rounding), and a one-run training must give the bits of a plain run.
    """
    if num_runs > 1:
        return jax.vmap(fn, in_axes=in_axes)

    @functools.wraps(fn)  # the program keeps fn's name (jit_run in the compilation cache)
    def single(*args):
        axes = in_axes if isinstance(in_axes, tuple) else (in_axes,) * len(args)
        squeezed = [a if axis is None else tree_map(lambda x: x[0], a) for a, axis in zip(args, axes, strict=True)]
        return tree_map(lambda x: x[None], fn(*squeezed))

    return single


def shared_learner(configs: Sequence[TrainConfig]) -> MetaLearner:
    """The learner of configs that train as one program: they may differ in seed and hyperparameters
    (not in iterations: the host runs one loop).

    ConfigError naming the first config that differs in anything else.
    """
    first = configs[0]
    learner = MetaLearner.from_config(first)
    for index, config in enumerate(configs[1:], 1):
        # the seed is the state's key and the hyperparameters are its data, not the program's
        same = config.replace(seed=first.seed, **{name: getattr(first, name) for name in Hyperparams._fields})
        if same != first:
            raise ConfigError(
                f"config {index} differs from config 0 in more than its seed and hyperparameters: "
                "runs trained together share one program"
            )
        if config.iterations != first.iterations:  # data to the program, but the host's loop is one
            raise ConfigError(
                f"config {index} trains {config.iterations} iterations and config 0 {first.iterations}: "
                "runs trained together train equally long"
            )
    return learner


def _sharded(learner: MetaLearner) -> MetaLearner:
    return dataclasses.replace(learner, task_axis=TASKS)


def _shard_map(fn: Callable, mesh: Mesh, in_specs, out_specs) -> Callable:
    # check_vma=False: gradients inside are per device, averaged by the learner's explicit pmean
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)


def make_chunk_runner(
    learner: MetaLearner, state: TrainState, mesh: Mesh | None = None
) -> Callable[[TrainState, int], tuple]:
    """A jitted (state[runs], n) -> (state[runs], metrics[runs, chunk]) running n <= chunk iterations.

    The chunk is `learner.iteration` n times in a `fori_loop`, its metrics buffered, mapped over
    the state's leading runs axis (`over_runs`). With `mesh`, the state is sharded over that
    axis (`norml.parallel.place`) and the metrics come back replicated.

    Kept per learner (its spec, env, algorithm and networks): runs that differ only in
    hyperparameters (the state's traced `hyperparams` and initial parameters) share one program.
    """
    return _chunk_runner(learner, int(state.iteration.shape[0]), mesh)


@functools.lru_cache(maxsize=16)
def _chunk_runner(learner: MetaLearner, num_runs: int, mesh: Mesh | None) -> Callable[[TrainState, int], tuple]:
    chunk = learner.spec.iterations_per_call

    def chunk_loop(learner: MetaLearner, num_runs: int) -> Callable:
        def run(state, n):
            metric_shapes = jax.eval_shape(learner.iteration, state)[1]  # traced where the mesh axes are bound
            buffers = tree_map(lambda s: jnp.zeros((chunk, *s.shape), s.dtype), metric_shapes)

            def body(i, carry):
                state, buffers = carry
                state, metrics = learner.iteration(state)
                return state, tree_map(lambda b, m: b.at[i].set(m), buffers, metrics)

            return jax.lax.fori_loop(0, n, body, (state, buffers))

        return over_runs(run, num_runs, in_axes=(0, None))

    if mesh is None:
        return jax.jit(chunk_loop(learner, num_runs), compiler_options=compiler_options())
    local = chunk_loop(_sharded(learner), num_runs // mesh.shape[SEEDS])

    def body(state, n):
        state, buffers = local(state, n)
        return state, jax.lax.all_gather(buffers, SEEDS, axis=0, tiled=True)

    return jax.jit(_shard_map(body, mesh, (P(SEEDS), P()), (P(SEEDS), P())), compiler_options=compiler_options())


@functools.lru_cache(maxsize=16)
def _evaluation_program(learner: MetaLearner, num_runs: int, mesh: Mesh | None) -> Callable:
    """A jitted (params[runs], hyperparams[runs], iteration) -> {"pre_returns", "post_returns"}:
    [runs, tasks, episodes], norml.evaluation's held-out evaluation with the key
    `heldout_key(EVAL_SEED, iteration)` (its rule), so every run and every evaluation of the
    same iteration sees the same episodes."""

    def program(evaluator: MetaLearner, runs: int) -> Callable:
        evaluate = heldout_evaluation(evaluator)

        def run(params, hyperparams, iteration):
            def one(p, h):
                return evaluate(p, h, heldout_key(EVAL_SEED, iteration))  # the run's fixed alpha adapts

            return over_runs(one, runs)(params, hyperparams)

        return run

    if mesh is None:
        return jax.jit(program(learner, num_runs), compiler_options=compiler_options())
    local = program(_sharded(learner), num_runs // mesh.shape[SEEDS])

    def body(params, hyperparams, iteration):
        return jax.lax.all_gather(local(params, hyperparams, iteration), SEEDS, axis=0, tiled=True)

    return jax.jit(_shard_map(body, mesh, (P(SEEDS), P(SEEDS), P()), P()), compiler_options=compiler_options())


def make_evaluator(learner: MetaLearner, num_runs: int = 1, mesh: Mesh | None = None) -> Callable[..., list[dict]]:
    """A jitted held-out evaluation: mean returns and 95 % CI half-widths before/after adaptation.

    `evaluate(state, iteration=None)` takes a state with a leading runs axis; returns one dict
    per run (every run sees the same tasks). Kept per learner.
    """
    run = _evaluation_program(learner, num_runs, mesh)

    def evaluate(state: TrainState, iteration: int | None = None) -> list[dict]:
        """`iteration` (the iterations done; default: read from a one-device `state`) seeds the episodes."""
        iteration = int(state.iteration[0]) if iteration is None else iteration
        out = parallel.to_host(run(state.params, state.hyperparams, iteration))
        results = []
        for i in range(num_runs):
            # [tasks, episodes]: CI over task means
            pre, pre_hw = per_task_mean_and_ci(np.asarray(out["pre_returns"][i]))
            post, post_hw = per_task_mean_and_ci(np.asarray(out["post_returns"][i]))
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


def init_states(learner: MetaLearner, hyper: Hyperparams | Sequence[Hyperparams], seeds: list[int]) -> TrainState:
    """The initial states of `seeds`, stacked on a leading runs axis (one compile, not ~100 eager
    ops; one program for configs that differ only in hyperparameters).

    `hyper`: every run's hyperparameters (scalars), or one `Hyperparams` per seed.
    """
    each = [hyper] * len(seeds) if isinstance(hyper, Hyperparams) else list(hyper)
    if len(each) != len(seeds):
        raise ValueError(f"{len(each)} hyperparameter sets for {len(seeds)} seeds")
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    return _init_program(learner, len(seeds))(keys, tree_map(lambda *h: jnp.stack(h), *each))


@functools.lru_cache(maxsize=16)
def _init_program(learner: MetaLearner, num_runs: int) -> Callable:
    return jax.jit(over_runs(learner.init, num_runs))


def clear_programs() -> None:
    """Forget the compiled programs kept per learner structure (the next training compiles afresh)."""
    for cached in (_chunk_runner, _evaluation_program, _init_program):
        cached.cache_clear()
