"""The point agent against its closed-form dynamics (paper section 6)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml import envs
from norml.envs.point import PointState, PointTask
from norml.networks import GaussianPolicy
from norml.rollouts import episode_returns, rollout_task


def reference_step(position, action, phi, sparse):
    a = np.clip(action, -1, 1)
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    p = np.clip(position + rot @ a, -2, 2)
    d = np.linalg.norm(p - np.array([1.0, 0.0]))
    if sparse:
        return p, -1.0, d < 0.1
    return p, -d, False


@pytest.mark.parametrize("sparse", [False, True])
def test_step_matches_closed_form(sparse):
    env = envs.make("point-sparse" if sparse else "point-shaped")
    rng = np.random.default_rng(0)
    step = jax.jit(env.step)
    for _ in range(200):
        position = rng.uniform(-2, 2, 2)
        action = rng.normal(0, 1.5, 2)  # often outside [-1, 1]: exercises the clip
        phi = rng.uniform(0, 2 * np.pi)
        result = step(
            PointState(jnp.asarray(position, jnp.float32)),
            jnp.asarray(action, jnp.float32),
            PointTask(jnp.float32(phi)),
        )
        p, r, done = reference_step(position, action, phi, sparse)
        np.testing.assert_allclose(result.observation, p, atol=1e-5)
        np.testing.assert_allclose(result.reward, r, atol=1e-5)
        assert bool(result.terminated) == done


def test_env_constants_follow_the_paper():
    shaped, sparse = envs.make("point-shaped"), envs.make("point-sparse")
    assert (shaped.horizon, sparse.horizon) == (10, 100)
    state, obs = shaped.reset(jax.random.key(0), PointTask(jnp.float32(1.0)))
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    tasks = shaped.sample_tasks(jax.random.key(1), 4000)
    assert 0.0 <= float(tasks.rotation.min()) < 0.01 and 2 * np.pi - 0.01 < float(tasks.rotation.max()) <= 2 * np.pi
    # held-out tasks are fixed, whatever the run's key
    np.testing.assert_array_equal(shaped.heldout_tasks(5).rotation, sparse.heldout_tasks(5).rotation)


def test_reaching_the_goal_ends_the_sparse_episode_and_masks_the_rest():
    env = envs.make("point-sparse")
    policy = GaussianPolicy(2, 2, hidden=(3,), preprocess=env.normalize_observation)
    params = policy.init(jax.random.key(0), -30.0)
    params["mean"][-1]["w"] = jnp.zeros_like(params["mean"][-1]["w"])
    params["mean"][-1]["b"] = jnp.array([0.5, 0.0])  # two half steps reach (1, 0) with phi = 0
    act = functools.partial(policy.act_with_noise, params)
    batch = rollout_task(env, act, PointTask(jnp.float32(0.0)), jax.random.key(1), 3, env.horizon)
    valid = np.asarray(batch.valid)
    assert valid.shape == (3, 100)
    np.testing.assert_array_equal(valid[:, :2], True)
    np.testing.assert_array_equal(valid[:, 2:], False)
    np.testing.assert_array_equal(np.asarray(batch.terminated)[:, 1], True)
    np.testing.assert_allclose(episode_returns(batch), -2.0)
    # the frozen state after the end: next observation stays at the goal
    np.testing.assert_allclose(batch.transitions.next_observations[:, -1], [[1.0, 0.0]] * 3, atol=1e-5)


def test_shaped_episode_runs_to_the_horizon_with_unclipped_actions_stored():
    env = envs.make("point-shaped")
    # wide: many samples fall outside [-1, 1]
    policy = GaussianPolicy(2, 2, preprocess=env.normalize_observation)
    params = policy.init(jax.random.key(0), 1.0)
    act = functools.partial(policy.act_with_noise, params)
    batch = rollout_task(env, act, PointTask(jnp.float32(0.3)), jax.random.key(2), 5, env.horizon)
    assert bool(np.all(batch.valid)) and not bool(np.any(batch.terminated))
    assert float(jnp.max(jnp.abs(batch.transitions.actions))) > 1.0
    # the transitions chain: s_{t+1} of step t is s of step t+1
    np.testing.assert_array_equal(batch.transitions.next_observations[:, :-1], batch.transitions.observations[:, 1:])
    t = batch.transitions
    np.testing.assert_allclose(batch.log_probs, policy.log_prob(params, t.observations, t.actions), atol=1e-4)
