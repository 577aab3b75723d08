"""A config split into the learner's spec, the traced hyperparameters and host-only fields:
configs that differ only in beta, alpha, the initial log-std, the iterations or the seed build
one learner and share one compiled program, and each run still trains with its own values."""

from dataclasses import fields

import jax
import numpy as np
import pytest
from jax import monitoring

from norml.config import TrainConfig
from norml.learner import Hyperparams, LearnerSpec, MetaLearner
from norml.learner.spec import RUN_FIELDS
from norml.sweep.space import SWEPT
from norml.training import programs
from norml.training.train import train

TINY = dict(iterations=2, num_tasks=4, rollouts_per_task=5, horizon=10, eval_every=2, eval_tasks=2)
TINY.update(iterations_per_call=2, tensorboard=False, ppo_epochs=1, ppo_minibatches=1)
A = dict(outer_lr=6e-3, inner_lr_init=10.0, log_std_init=-0.75)
B = dict(outer_lr=1e-3, inner_lr_init=3.0, log_std_init=-1.5)

_compiles: list[str] = []
monitoring.register_event_duration_secs_listener(
    lambda event, secs, **kw: _compiles.append(event) if event.endswith("backend_compile_duration") else None
)


def compiles_during(fn):
    before = len(_compiles)
    out = fn()
    return out, len(_compiles) - before


def test_every_config_field_is_in_exactly_one_group():
    groups = [{f.name for f in fields(LearnerSpec)}, set(Hyperparams._fields), set(RUN_FIELDS)]
    assert len(RUN_FIELDS) == len(groups[2])
    names = [f.name for f in fields(TrainConfig)]
    assert {name: sum(name in g for g in groups) for name in names} == dict.fromkeys(names, 1)
    assert set().union(*groups) == set(names)  # and no group names a field TrainConfig lacks


def test_the_swept_fields_are_traced_ones():
    # every traced field but the budget, which a sweep keeps equal across its trials
    assert Hyperparams._fields == (*SWEPT, "iterations")


@pytest.mark.parametrize("steps", [1, 7, 300])
def test_the_traced_linear_decay_is_optaxs_schedule_bit_for_bit(steps):
    import jax.numpy as jnp
    import optax

    from norml.learner.meta_learner import linear_decay

    beta = jnp.asarray(3e-4, jnp.result_type(float))
    counts = jnp.arange(steps + 3, dtype=jnp.int32)  # past the end too: held at 0
    expected = jax.vmap(optax.linear_schedule(beta, 0.0, steps))(counts)
    traced = jax.jit(jax.vmap(lambda c, n: linear_decay(beta, n)(c), in_axes=(0, None)))
    assert np.array_equal(np.asarray(traced(counts, jnp.asarray(steps, jnp.int32))), np.asarray(expected))
    assert float(expected[-1]) == 0.0 and float(expected[0]) == pytest.approx(3e-4)


def test_configs_differing_in_hyperparameters_or_the_seed_build_one_learner(small_config):
    a, b = (MetaLearner.from_config(small_config(TINY, h, seed=s, iterations=i)) for h, s, i in ((A, 0, 2), (B, 7, 9)))
    assert a == b and hash(a) == hash(b)
    other = MetaLearner.from_config(small_config(TINY, A, num_tasks=8))
    assert other != a  # a field of the spec makes another learner


@pytest.mark.slow
def test_configs_differing_in_hyperparameters_share_every_program(small_config, fresh_programs):
    train(small_config(TINY, A))  # compiles (or finds) init, the chunk and the evaluation
    result, compiled = compiles_during(lambda: train(small_config(TINY, B, seed=3, iterations=4)))
    assert compiled == 0  # another budget too: the linear schedule's length is data
    first = result.metrics[0]  # the parameters before the first update: B's own values
    assert first["log_std"] == pytest.approx(B["log_std_init"])
    assert first["inner_lr_norm"] == pytest.approx(B["inner_lr_init"])  # norml's fixed alpha
    assert len(result.metrics) == 4
    _, compiled = compiles_during(lambda: train(small_config(TINY, A, num_tasks=8)))
    assert compiled > 0  # another spec is another program


@pytest.mark.slow
def test_the_iteration_is_traced_once_for_every_hyperparameter_and_seed(small_config, monkeypatch, fresh_programs):
    traces = []
    real = MetaLearner.sample_train

    def counted(self, params, tasks, key):
        traces.append(self.spec.num_tasks)  # runs while jax traces, never in the compiled program
        return real(self, params, tasks, key)

    monkeypatch.setattr(MetaLearner, "sample_train", counted)
    train(small_config(TINY, A, eval_every=0))
    assert len(traces) >= 1
    first = len(traces)
    train(small_config(TINY, B, eval_every=0, seed=5))
    train(small_config(TINY, A, eval_every=0, seed=9, log_std_init=-2.0))
    assert len(traces) == first
    train(small_config(TINY, A, eval_every=0, num_tasks=2))
    assert len(traces) > first and traces[-1] == 2


@pytest.mark.slow
@pytest.mark.parametrize("beta", [2e-3, 5e-2])
def test_adams_first_step_moves_the_parameters_by_the_traced_rate(small_config, beta):
    """Adam's first step is beta * g / (|g| + eps) per element: the largest move is beta."""
    config = small_config(TINY, A, outer_lr=beta, iterations=1, iterations_per_call=1, eval_every=0)
    learner = MetaLearner.from_config(config)
    state = programs.init_states(learner, Hyperparams.from_config(config), [0])
    runner = programs.make_chunk_runner(learner, state)
    after, _ = runner(state, 1)
    moves = jax.tree_util.tree_map(
        lambda x, y: np.max(np.abs(np.asarray(x) - np.asarray(y))), after.params, state.params
    )
    assert max(jax.tree_util.tree_leaves(moves)) == pytest.approx(beta, rel=1e-3)


def test_a_shared_program_carries_nothing_from_one_run_to_the_next(small_config):
    programs.clear_programs()
    alone = train(small_config(TINY, B)).metrics
    train(small_config(TINY, A))
    again = train(small_config(TINY, B)).metrics
    timing = ("wall_time", "time_per_iteration", "env_steps_per_second")
    assert [{k: v for k, v in r.items() if k not in timing} for r in again] == [
        {k: v for k, v in r.items() if k not in timing} for r in alone
    ]
