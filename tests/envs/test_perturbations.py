"""Perturbations as task transforms, against closed forms written here in numpy."""

from __future__ import annotations

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml import envs
from norml.envs.cartpole import CartpoleEnv
from norml.envs.perturbations import (
    ActionLinearMap,
    ActionRotation,
    ActuatorGain,
    ActuatorPermutation,
    BiasParams,
    Compose,
    GainParams,
    ObservationBias,
    PermutationParams,
    RotationParams,
    perturb,
)
from norml.envs.point import PointMassEnv, PointState


def rotation_matrix(angle: float) -> np.ndarray:
    return np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])


def test_rotation_is_the_rotation_matrix_on_any_pair_of_dims():
    rng = np.random.default_rng(0)
    for _ in range(20):
        angle, action = rng.uniform(0, 2 * np.pi), rng.uniform(-1, 1, 3)
        got = ActionRotation(dims=(0, 2)).action(jnp.asarray(action), RotationParams(jnp.float32(angle)))
        want = action.copy()
        want[[0, 2]] = rotation_matrix(angle) @ action[[0, 2]]
        np.testing.assert_allclose(got, want, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(got), np.linalg.norm(action), rtol=1e-5)


def test_linear_map_gain_and_permutation_closed_forms():
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, 4).astype(np.float32)
    matrix = rng.normal(size=(4, 4)).astype(np.float32)
    np.testing.assert_allclose(
        ActionLinearMap(4).action(jnp.asarray(a), envs.perturbations.LinearMapParams(jnp.asarray(matrix))),
        matrix @ a,
        rtol=1e-5,
    )
    gain = np.array([0.5, -1.2, 1.0, 2.0], np.float32)
    np.testing.assert_allclose(ActuatorGain(4).action(jnp.asarray(a), GainParams(jnp.asarray(gain))), gain * a)
    swap = ActuatorPermutation(pairs=((0, 3), (1, 2)))
    np.testing.assert_array_equal(swap.action(jnp.asarray(a), PermutationParams(jnp.float32(1.0))), a[[3, 2, 1, 0]])
    np.testing.assert_array_equal(swap.action(jnp.asarray(a), PermutationParams(jnp.float32(0.0))), a)


def test_task_distributions():
    key = jax.random.key(3)
    gains = ActuatorGain(3, low=0.5, high=1.5, flip=0.25).sample(key, 4000).gain
    assert gains.shape == (4000, 3)
    assert float(jnp.abs(gains).min()) >= 0.5 and float(jnp.abs(gains).max()) <= 1.5
    assert abs(float(jnp.mean(gains < 0)) - 0.25) < 0.03
    swaps = ActuatorPermutation().sample(key, 10).swap
    assert float(swaps.sum()) == 5.0  # balanced: half swapped
    np.testing.assert_array_equal(ActuatorPermutation().heldout(key, 4).swap, [0, 1, 0, 1])
    bias = ObservationBias(2, 0.1).sample(key, 4000).bias
    assert -0.1 <= float(bias.min()) < -0.099 and 0.099 < float(bias.max()) <= 0.1
    linear = ActionLinearMap(2, scale=0.3).sample(key, 4000).matrix
    np.testing.assert_allclose(np.asarray(linear).mean(0), np.eye(2), atol=0.03)
    np.testing.assert_allclose(np.asarray(linear).std(0), np.full((2, 2), 0.3), atol=0.02)


def test_actions_are_clipped_to_the_policy_box_before_the_map():
    family = perturb(PointMassEnv(action_bound=None), ActionRotation(), "p")
    state = PointState(jnp.zeros(2))
    out = family.step(state, jnp.array([3.0, 0.0]), RotationParams(jnp.float32(math.pi / 2)))
    np.testing.assert_allclose(out.observation, [0.0, 1.0], atol=1e-6)  # clip to 1, then rotate


def test_observation_bias_changes_only_the_reading():
    robot = CartpoleEnv()
    family = perturb(robot, ObservationBias(2, 0.2), "c")
    key = jax.random.key(0)
    task = BiasParams(jnp.float32(0.15))
    s0, o0 = robot.reset(key, None)
    p0, q0 = family.reset(key, task)
    np.testing.assert_allclose(q0 - o0, [0, 0, 0.15, 0], atol=1e-7)
    for t in range(30):
        action = jnp.array([math.sin(t)])
        r, p = robot.step(s0, action, None), family.step(p0, action, task)
        np.testing.assert_array_equal(r.state.physics, p.state.physics)  # the same physics
        assert float(r.reward) == float(p.reward) and bool(r.terminated) == bool(p.terminated)
        np.testing.assert_allclose(p.observation - r.observation, [0, 0, 0.15, 0], atol=1e-6)
        s0, p0 = r.state, p.state


def test_compose_applies_in_order_and_draws_independent_parts():
    combo = Compose((ActionRotation(), ActuatorGain(2, flip=0.5)))
    tasks = combo.sample(jax.random.key(0), 6)
    assert isinstance(tasks, tuple) and tasks[0].rotation.shape == (6,) and tasks[1].gain.shape == (6, 2)
    one = jax.tree_util.tree_map(lambda x: x[0], tasks)
    a = jnp.array([0.3, -0.7])
    want = np.asarray(one[1].gain) * (rotation_matrix(float(one[0].rotation)) @ np.asarray(a))
    np.testing.assert_allclose(combo.action(a, one), want, rtol=1e-5)
    key = jax.random.key(1)
    part = ActionRotation().sample(jax.random.fold_in(key, 0), 3).rotation
    np.testing.assert_array_equal(combo.heldout(key, 3)[0].rotation, part)
    assert not np.array_equal(np.asarray(part), np.asarray(ActionRotation().sample(key, 3).rotation))
    assert combo.changes_actions and not Compose((ObservationBias(0, 1.0),)).changes_actions


@pytest.mark.slow
def test_families_are_hashable_values_and_train():
    a = perturb(PointMassEnv(), ActuatorGain(2, flip=0.5), "pm-gain", heldout_seed=3)
    b = perturb(PointMassEnv(), ActuatorGain(2, flip=0.5), "pm-gain", heldout_seed=3)
    assert a == b and hash(a) == hash(b) and a != perturb(PointMassEnv(), ActuatorGain(2), "pm-gain", 3)
    np.testing.assert_array_equal(a.heldout_tasks(4).gain, b.heldout_tasks(4).gain)
    from norml.config import TrainConfig
    from norml.learner import Hyperparams, MetaLearner

    config = TrainConfig(num_tasks=2, rollouts_per_task=3, horizon=5, iterations=2)
    learner = MetaLearner.from_config(config, env=a)
    assert learner.env is a
    state, metrics = jax.jit(learner.iteration)(learner.init(jax.random.key(0), Hyperparams.from_config(config)))
    assert bool(metrics["parameters_finite"]) and np.isfinite(float(metrics["post_return"]))


@pytest.mark.parametrize("name", ["point-shaped", "point-sparse", "cartpole-sensor"])
def test_the_paper_families_are_perturbed_robots(name):
    family = envs.make(name)
    assert isinstance(family, envs.PerturbedEnv)
    kind = ObservationBias if name == "cartpole-sensor" else ActionRotation
    assert isinstance(family.perturbation, kind)


def test_each_family_says_when_a_task_lies_outside_its_training_tasks():
    from norml.envs.perturbations import ActuatorSigns, SignParams
    from norml.envs.single_task import SingleTaskEnv

    key = jax.random.key(3)
    families = [
        ActionRotation(),
        ActionRotation(low=0.0, high=1.0),
        ActuatorPermutation(),
        ActuatorGain(3),
        ActuatorGain(3, flip=0.5),
        ActuatorSigns.all_reversed(2),
        ObservationBias(2, 0.2),
        ActionLinearMap(2),
        Compose((ObservationBias(0, 0.5), ActuatorPermutation())),
    ]
    for family in families:  # every task training draws lies inside
        tasks = family.sample(key, 16)
        for i in range(16):
            assert family.outside(jax.tree_util.tree_map(lambda a, i=i: a[i], tasks)) is None, family
    f32 = jnp.float32
    cases = [
        (
            ActionRotation(low=0.0, high=1.0),
            RotationParams(f32(2.0)),
            r"rotation 2 rad is outside .*\[0, 1\] \(mod 2 pi\)",
        ),
        (ActuatorPermutation(), PermutationParams(f32(0.5)), r"swap 0.5 is not a training task"),
        (ActuatorGain(2), GainParams(jnp.array([1.0, 2.0])), r"\|gain\| in \[0.5, 1.5\], positive"),
        (ActuatorGain(2), GainParams(jnp.array([1.0, -1.0])), "positive"),
        (ActuatorSigns.all_reversed(2), SignParams(jnp.array([1.0, -1.0])), r"one of \[1, 1\], \[-1, -1\]"),
        (ObservationBias(2, 0.2), BiasParams(f32(-0.3)), r"bias -0.3 is outside the training range \[-0.2, 0.2\]"),
        (
            Compose((ObservationBias(0, 0.5), ActuatorPermutation())),
            (BiasParams(f32(1)), PermutationParams(f32(1))),
            "bias 1",
        ),
    ]
    for family, params, message in cases:
        assert re.search(message, family.outside(params) or ""), (family, message)
    assert ActionRotation().outside(RotationParams(f32(7.0))) is None  # any angle: the tasks are a full turn
    assert ObservationBias(2, 0.2).outside(BiasParams(f32(0.2))) is None  # float32 at the edge is inside
    assert ActionLinearMap(2).outside(None) is None  # unbounded: it cannot tell

    cartpole = envs.make("cartpole-sensor")
    why = cartpole.task_outside_training(BiasParams(f32(7)))
    assert why == "bias 7 is outside the training range [-0.1745, 0.1745]"
    assert envs.make("point-shaped").task_outside_training(RotationParams(f32(7))) is None
    oracle = SingleTaskEnv(cartpole, 1, 4)
    assert oracle.task_outside_training(oracle.task()) is None
    assert "held-out task 1 of 4 alone" in oracle.task_outside_training(BiasParams(f32(0)))
