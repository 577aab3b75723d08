"""The phase profiler times the iteration's own phases, in the order of the paper's Algorithm 3."""

import jax
import numpy as np
import pytest
from jax import monitoring

from norml.learner import Hyperparams, MetaLearner
from norml.learner.meta_learner import call_phase
from norml.training.profile import PHASE_TIMES, make_profiler, timed_phase_runner

TINY = dict(num_tasks=2, rollouts_per_task=3, horizon=4, policy_hidden=(4,), advantage_hidden=(3,), iterations=5)
PHASES = ["sample_train", "adapt_tasks_with_vjp", "sample_test", "outer_update"]


def tiny_state(small_config, **fields):
    config = small_config(TINY, **fields)
    learner = MetaLearner.from_config(config)
    return learner, learner.init(jax.random.key(0), Hyperparams.from_config(config))


@pytest.mark.slow
def test_the_iteration_runs_the_four_phases_in_order(small_config):
    learner, state = tiny_state(small_config)
    called = []

    def record(name, phase, *args):
        called.append(name)
        return call_phase(name, phase, *args)

    jax.jit(lambda s: learner.iteration(s, run=record))(state)
    assert called == PHASES
    assert sorted(name for names in PHASE_TIMES.values() for name in names) == sorted(PHASES)


@pytest.mark.slow
def test_phases_compiled_one_by_one_compute_the_fused_iteration(small_config):
    """What the profiler times is the training's iteration: split into four programs it gives
    the fused program's state to rounding, for the full-batch step and for PPO's minibatches."""
    for fields in ({}, {"ppo_epochs": 2, "ppo_minibatches": 2, "algo": "maml"}):
        learner, state = tiny_state(small_config, **fields)
        fused, fused_metrics = jax.jit(learner.iteration)(state)
        compiled: dict = {}
        seconds: dict = {}
        split, split_metrics = learner.iteration(state, run=timed_phase_runner(compiled, seconds))
        assert sorted(compiled) == sorted(seconds) == sorted(PHASES)
        assert all(t > 0 for t in seconds.values())
        leaves = zip(jax.tree_util.tree_leaves(fused.params), jax.tree_util.tree_leaves(split.params), strict=True)
        for a, b in leaves:
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(fused_metrics["outer_loss"], split_metrics["outer_loss"], rtol=1e-5, atol=1e-7)
        assert int(split.iteration) == int(fused.iteration) == 1


@pytest.mark.slow
def test_a_profile_reports_each_time_and_compiles_its_phases_once(small_config):
    learner, state = tiny_state(small_config)
    compiles: list[str] = []
    monitoring.register_event_duration_secs_listener(
        lambda event, secs, **kw: compiles.append(event) if event.endswith("backend_compile_duration") else None
    )
    profile = make_profiler(learner)
    first = profile(state)
    assert set(first) == set(PHASE_TIMES) and all(v > 0 for v in first.values())
    after, _ = jax.jit(learner.iteration)(state)
    before = len(compiles)
    second = profile(after)  # another state, and another VJP, through the same four programs
    assert len(compiles) == before
    assert set(second) == set(PHASE_TIMES) and all(v > 0 for v in second.values())
