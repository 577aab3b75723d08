"""Where a meta-iteration's time goes: its phases compiled and timed one by one.

The training iteration is one fused program, so its phases cannot be timed inside it. At a
profiling iteration the same phases (sampling D_train and D_test, the inner step, the outer
gradient and Adam step) run as separate compiled calls on the current state; their seconds
are an estimate of the split (their sum is usually a little above the fused iteration's).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax

from norml.learner import MetaLearner, TrainState


def _timed(fn, *args) -> tuple[float, object]:
    jax.block_until_ready(fn(*args))  # compile (first time) and warm up
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - start, out


def make_profiler(learner: MetaLearner) -> Callable[[TrainState], dict[str, float]]:
    num_tasks = learner.config.num_tasks
    sample_train = jax.jit(
        lambda params, tasks, key: learner.sample(params["policy"], tasks, key, per_task_params=False)
    )
    adapt = jax.jit(learner.adapt_tasks)
    sample_test = jax.jit(lambda adapted, tasks, key: learner.sample(adapted, tasks, key, per_task_params=True))

    def outer(params, opt_state, train, test):
        advantages = jax.vmap(learner.outer_advantages)(test)
        grads = jax.grad(learner.outer_loss)(params, train, test, advantages)
        return learner.apply_gradients(params, opt_state, grads)

    outer = jax.jit(outer)

    def profile(state: TrainState) -> dict[str, float]:
        task_key, train_key, test_key = jax.random.split(state.key, 3)
        tasks = learner.env.sample_tasks(task_key, num_tasks)
        t_train, train = _timed(sample_train, state.params, tasks, train_key)
        t_adapt, adapted = _timed(adapt, state.params, train)
        t_test, test = _timed(sample_test, adapted, tasks, test_key)
        t_outer, _ = _timed(outer, state.params, state.opt_state, train, test)
        return {"time_sampling": t_train + t_test, "time_adaptation": t_adapt, "time_outer_update": t_outer}

    return profile
