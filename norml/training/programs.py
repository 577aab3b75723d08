"""The compiled programs of a training: chunks of meta-iterations, held-out evaluation, init.

Every program takes states with a leading seed axis. Without a mesh it runs on one device (one
seed as the plain unbatched program, several vmapped). With a mesh (norml.parallel) it is a
`shard_map` over the (seeds, tasks) axes: each device runs its seeds' iterations on its slice
of the tasks, the learner averages over the task axis, and the metrics come back whole.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from norml import parallel
from norml.evaluation import EVAL_SEED, heldout_key
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.parallel import SEEDS, TASKS
from norml.statistics import per_task_mean_and_ci

# On CPU, LLVM's -O1 compiles this program ~25 % faster than the default -O2 and runs it as fast.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}

tree_map = jax.tree_util.tree_map


def compiler_options() -> dict | None:
    return COMPILER_OPTIONS if jax.default_backend() == "cpu" else None


def seed_state(state: TrainState, index: int) -> TrainState:
    """Seed `index` of a state whose leaves have a leading seeds axis."""
    return tree_map(lambda a: a[index], state)


def over_seeds(fn: Callable, num_seeds: int, in_axes: tuple | int = 0) -> Callable:
    """`fn` mapped over a leading seed axis of its (in_axes-0) arguments and of its outputs.

    One seed runs `fn` itself on the squeezed arguments: XLA compiles a batch of one
    differently (other rounding), and a one-seed run must give the bits of a plain run.
    """
    if num_seeds > 1:
        return jax.vmap(fn, in_axes=in_axes)

    def single(*args):
        axes = in_axes if isinstance(in_axes, tuple) else (in_axes,) * len(args)
        squeezed = [a if axis is None else tree_map(lambda x: x[0], a) for a, axis in zip(args, axes, strict=True)]
        return tree_map(lambda x: x[None], fn(*squeezed))

    return single


def _chunk_loop(step: Callable, chunk: int) -> Callable[[TrainState, int], tuple]:
    """(state, n) -> (state, metrics[chunk, ...]): `step` n times in a fori_loop, metrics buffered."""

    def run(state, n):
        metric_shapes = jax.eval_shape(step, state)[1]  # traced where `step`'s mesh axes are bound
        buffers = tree_map(lambda s: jnp.zeros((chunk, *s.shape), s.dtype), metric_shapes)

        def body(i, carry):
            state, buffers = carry
            state, metrics = step(state)
            return state, tree_map(lambda b, m: b.at[i].set(m), buffers, metrics)

        return jax.lax.fori_loop(0, n, body, (state, buffers))

    return run


def _seeds_chunk(learner: MetaLearner, num_seeds: int, chunk: int) -> Callable[[TrainState, int], tuple]:
    """(state[seeds], n) -> (state[seeds], metrics[chunk, seeds]) on one device."""
    if num_seeds > 1:
        return _chunk_loop(jax.vmap(learner.iteration), chunk)
    loop = _chunk_loop(learner.iteration, chunk)

    def run(state, n):
        state, buffers = loop(seed_state(state, 0), n)
        return tree_map(lambda x: x[None], state), tree_map(lambda b: b[:, None], buffers)

    return run


def _sharded(learner: MetaLearner) -> MetaLearner:
    return dataclasses.replace(learner, task_axis=TASKS)


def _shard_map(fn: Callable, mesh: Mesh, in_specs, out_specs) -> Callable:
    # check_vma=False: gradients inside are per device, averaged by the learner's explicit pmean
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)


def make_chunk_runner(
    learner: MetaLearner, state: TrainState, mesh: Mesh | None = None
) -> Callable[[TrainState, int], tuple]:
    """A jitted (state, n) -> (state, metrics[chunk, seed]) running n <= chunk iterations.

    `state` carries a leading seed axis and every iteration is vmapped over it: one run is the
    one-seed case, several seeds train in one compiled program. One seed loops over the squeezed
    state, so its program is the plain, unbatched one. With `mesh`, the state is sharded over
    its seed axis (`norml.parallel.place`) and the metrics come back replicated.

    Kept per learner (its spec, env, algorithm and networks): the configs of a sweep's trials,
    which differ only in hyperparameters (the state's traced `hyperparams` and initial
    parameters), share one program.
    """
    return _chunk_runner(learner, int(state.iteration.shape[0]), mesh)


@functools.lru_cache(maxsize=16)
def _chunk_runner(learner: MetaLearner, num_seeds: int, mesh: Mesh | None) -> Callable[[TrainState, int], tuple]:
    chunk = learner.spec.iterations_per_call
    if mesh is None:
        return jax.jit(_seeds_chunk(learner, num_seeds, chunk), compiler_options=compiler_options())
    local = _seeds_chunk(_sharded(learner), num_seeds // mesh.shape[SEEDS], chunk)

    def body(state, n):
        state, buffers = local(state, n)
        return state, jax.lax.all_gather(buffers, SEEDS, axis=1, tiled=True)

    return jax.jit(_shard_map(body, mesh, (P(SEEDS), P()), (P(SEEDS), P())), compiler_options=compiler_options())


def make_evaluation_program(
    learner: MetaLearner, num_seeds: int = 1, mesh: Mesh | None = None
) -> Callable[[dict, Hyperparams, int], dict[str, jax.Array]]:
    """A jitted (params[seeds], hyperparams[seeds], iteration) -> {"pre_returns", "post_returns"}:
    [seeds, tasks, episodes]. `hyperparams` are a TrainState's (the fixed alpha adapts).

    Held-out tasks (`eval_tasks` of them) with the key `heldout_key(EVAL_SEED, iteration)`
    (norml.evaluation's rule), so every seed and every evaluation of the same iteration sees the
    same episodes.
    Kept per learner: configs that differ only in hyperparameters share it.
    """
    return _evaluation_program(learner, num_seeds, mesh)


@functools.lru_cache(maxsize=16)
def _evaluation_program(learner: MetaLearner, num_seeds: int, mesh: Mesh | None) -> Callable:
    tasks = learner.env.heldout_tasks(learner.spec.eval_tasks)

    def program(evaluator: MetaLearner, seeds: int) -> Callable:
        def run(params, hyperparams, iteration):
            key = heldout_key(EVAL_SEED, iteration)

            def evaluate(p, h, k):
                return evaluator.evaluate(p, h, tasks, k)

            return over_seeds(evaluate, seeds, in_axes=(0, 0, None))(params, hyperparams, key)

        return run

    if mesh is None:
        return jax.jit(program(learner, num_seeds), compiler_options=compiler_options())
    local = program(_sharded(learner), num_seeds // mesh.shape[SEEDS])

    def body(params, hyperparams, iteration):
        return jax.lax.all_gather(local(params, hyperparams, iteration), SEEDS, axis=0, tiled=True)

    return jax.jit(_shard_map(body, mesh, (P(SEEDS), P(SEEDS), P()), P()), compiler_options=compiler_options())


def make_evaluator(learner: MetaLearner, num_seeds: int = 1, mesh: Mesh | None = None) -> Callable[..., list[dict]]:
    """A jitted held-out evaluation: mean returns and 95 % CI half-widths before/after adaptation.

    `evaluate(state, iteration=None)` takes a state with a leading seed axis; returns one dict
    per seed (every seed sees the same tasks).
    """
    run = make_evaluation_program(learner, num_seeds, mesh)

    def evaluate(state: TrainState, iteration: int | None = None) -> list[dict]:
        """`iteration` (the iterations done; default: read from a one-device `state`) seeds the episodes."""
        iteration = int(state.iteration[0]) if iteration is None else iteration
        out = parallel.to_host(run(state.params, state.hyperparams, iteration))
        results = []
        for i in range(num_seeds):
            pre, pre_hw = per_task_mean_and_ci(
                np.asarray(out["pre_returns"][i])
            )  # [tasks, episodes]: CI over task means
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


def init_states(learner: MetaLearner, hyper: Hyperparams, seeds: list[int]) -> TrainState:
    """The initial states of `seeds` with the hyperparameters `hyper` (scalars), stacked on a
    leading seed axis (one compile, not ~100 eager ops; one program for configs that differ only
    in hyperparameters)."""
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    return _init_program(learner, len(seeds))(keys, hyper)


@functools.lru_cache(maxsize=16)
def _init_program(learner: MetaLearner, num_seeds: int) -> Callable:
    return jax.jit(over_seeds(learner.init, num_seeds, in_axes=(0, None)))


def clear_programs() -> None:
    """Forget the compiled programs kept per learner (the next training compiles afresh)."""
    for cached in (_chunk_runner, _evaluation_program, _init_program):
        cached.cache_clear()
