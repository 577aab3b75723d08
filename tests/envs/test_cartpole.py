"""The JAX cartpole-sensor env against gymnasium's own CartPole physics, and its task rules."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.classic_control import CartPoleEnv

from norml import envs
from norml.config import TrainConfig
from norml.envs.cartpole import (
    MAX_BIAS,
    THETA_DOT_SCALE,
    THETA_LIMIT,
    X_DOT_SCALE,
    CartpoleEnv,
    CartpoleState,
    CartpoleTask,
    cartpole_sensor_env,
    dynamics,
    failed,
)
from norml.networks import GaussianPolicy
from norml.rollouts import rollout_task

DEG = math.pi / 180
# float32 (JAX) against float64 (gymnasium): one step from the same state
STEP_ATOL, STEP_RTOL = 2e-6, 2e-5


def gym_step(gym_env: CartPoleEnv, state: np.ndarray, force: float) -> np.ndarray:
    """gymnasium's CartPole step from `state` under `force` newtons (magnitude + sign as its action)."""
    gym_env.state = np.asarray(state, np.float64)
    gym_env.steps_beyond_terminated = None
    gym_env.force_mag = abs(float(force))
    gym_env.step(1 if force > 0 else 0)
    return np.asarray(gym_env.state, np.float64)


@pytest.fixture(scope="module")
def gym_cartpole():
    env = CartPoleEnv()
    assert env.kinematics_integrator == "euler"
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def env():
    return cartpole_sensor_env()


def one_task(bias_deg: float) -> CartpoleTask:
    return CartpoleTask(jnp.float32(bias_deg * DEG))


def test_constants_match_gymnasium(gym_cartpole):
    g = gym_cartpole
    assert (g.gravity, g.masscart, g.masspole, g.length, g.tau) == (9.8, 1.0, 0.1, 0.5, 0.02)
    assert g.x_threshold == 2.4 and g.theta_threshold_radians == pytest.approx(THETA_LIMIT)


def test_one_step_matches_gymnasium_along_trajectories(env, gym_cartpole):
    """Every step of 40 random-force trajectories, each from gymnasium's (float64) state."""
    rng = np.random.default_rng(0)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None)))
    task = one_task(7.0)
    states = rng.uniform(-0.05, 0.05, (40, 4))
    checked = 0
    for _ in range(150):
        actions = rng.uniform(-1.3, 1.3, (40, 1))  # beyond +-1 too: the env must clip to +-10 N
        forces = 10.0 * np.clip(actions[:, 0], -1, 1)
        result = step(CartpoleState(jnp.asarray(states, jnp.float32)), jnp.asarray(actions, jnp.float32), task)
        expected = np.stack([gym_step(gym_cartpole, s, f) for s, f in zip(states, forces, strict=True)])
        np.testing.assert_allclose(np.asarray(result.state.physics), expected, atol=STEP_ATOL, rtol=STEP_RTOL)
        gym_done = (np.abs(expected[:, 0]) > 2.4) | (np.abs(expected[:, 2]) > THETA_LIMIT)
        np.testing.assert_array_equal(np.asarray(result.terminated), gym_done)
        checked += len(states)
        # restart failed trajectories so the states keep covering the live region
        states = np.where(gym_done[:, None], rng.uniform(-0.05, 0.05, (40, 4)), expected)
    assert checked == 6000


def test_trajectory_matches_gymnasium(env, gym_cartpole):
    """40 free-running steps from the same states: float32 rounding grows (the pole is unstable)."""
    rng = np.random.default_rng(1)
    step = jax.jit(env.step)
    task = one_task(0.0)
    for _ in range(5):
        start = rng.uniform(-0.05, 0.05, 4)
        forces = rng.uniform(-3.0, 3.0, 40)  # gentle forces: the episode stays alive
        state = CartpoleState(jnp.asarray(start, jnp.float32))
        gym_state = start
        for force in forces:
            state = step(state, jnp.asarray([force / 10.0], jnp.float32), task).state
            gym_state = gym_step(gym_cartpole, gym_state, force)
        np.testing.assert_allclose(np.asarray(state.physics), gym_state, atol=1e-4, rtol=1e-4)


def test_reset_distribution_and_determinism(env):
    task = one_task(-6.0)
    keys = jax.random.split(jax.random.key(3), 2000)
    states, obs = jax.vmap(env.reset, in_axes=(0, None))(keys, task)
    physics = np.asarray(states.physics)
    assert physics.shape == (2000, 4)
    assert np.all(np.abs(physics) <= 0.05)
    assert np.all(physics.std(0) > 0.025)  # uniform on [-0.05, 0.05]: std 0.029
    again, _ = env.reset(keys[0], task)
    np.testing.assert_array_equal(np.asarray(again.physics), physics[0])
    np.testing.assert_allclose(np.asarray(obs[:, 2]), physics[:, 2] + (-6.0 * DEG), atol=1e-7)
    np.testing.assert_array_equal(np.asarray(obs[:, [0, 1, 3]]), physics[:, [0, 1, 3]])


@pytest.mark.parametrize(
    "state, should_fail",
    [
        ((2.39, 1.0, 0.0, 0.0), True),  # x reaches 2.41
        ((-2.39, -1.0, 0.0, 0.0), True),
        ((2.3, 1.0, 0.0, 0.0), False),
        ((0.0, 0.0, 11.9 * DEG, 1.0), True),  # theta reaches ~13 degrees
        ((0.0, 0.0, -11.9 * DEG, -1.0), True),
        ((0.0, 0.0, 11.0 * DEG, 0.0), False),
    ],
)
def test_termination_and_reward(env, state, should_fail):
    for bias in (-10.0, 0.0, 10.0):  # the true angle decides, whatever the sensor reads
        result = env.step(CartpoleState(jnp.asarray(state, jnp.float32)), jnp.zeros(1), one_task(bias))
        assert bool(result.terminated) == should_fail
        assert float(result.reward) == (0.0 if should_fail else 1.0)
        assert float(result.info["theta"]) == pytest.approx(float(result.state.physics[2]))
        assert float(result.info["x"]) == pytest.approx(float(result.state.physics[0]))


def test_failure_limits_are_inclusive():
    assert bool(failed(jnp.array([2.4, 0.0, 0.0, 0.0])))
    assert bool(failed(jnp.array([0.0, 0.0, -THETA_LIMIT, 0.0])))
    assert not bool(failed(jnp.array([2.3999, 0.0, THETA_LIMIT * 0.999, 0.0])))


def test_bias_changes_only_the_angle_reading(env):
    key = jax.random.key(5)
    actions = jax.random.uniform(jax.random.key(6), (300, 1), minval=-1.0, maxval=1.0)

    def run(task):
        state, obs = env.reset(key, task)

        def body(state, action):
            r = env.step(state, action, task)
            return r.state, (r.state.physics, r.observation, r.reward, r.terminated)

        return obs, jax.lax.scan(body, state, actions)[1]

    obs_a, (phys_a, o_a, r_a, d_a) = run(one_task(-9.0))
    obs_b, (phys_b, o_b, r_b, d_b) = run(one_task(8.0))
    np.testing.assert_array_equal(np.asarray(phys_a), np.asarray(phys_b))
    np.testing.assert_array_equal(np.asarray(r_a), np.asarray(r_b))
    np.testing.assert_array_equal(np.asarray(d_a), np.asarray(d_b))
    assert np.any(np.asarray(d_a))  # the random actions do fail at some point
    np.testing.assert_allclose(np.asarray(o_b - o_a)[:, 2], 17.0 * DEG, atol=1e-5)  # float32 rounding
    np.testing.assert_array_equal(np.asarray(o_b - o_a)[:, [0, 1, 3]], 0.0)
    np.testing.assert_allclose(np.asarray(obs_b - obs_a), [0.0, 0.0, 17.0 * DEG, 0.0], atol=1e-5)


def test_tasks(env):
    bias = np.asarray(env.sample_tasks(jax.random.key(0), 5000).bias)
    assert np.all(np.abs(bias) <= MAX_BIAS) and MAX_BIAS == pytest.approx(10 * DEG)  # noqa: SIM300 (the value under test)
    assert bias.min() < -9.9 * DEG and bias.max() > 9.9 * DEG
    assert abs(bias.mean()) < 0.2 * DEG
    held = np.asarray(env.heldout_tasks(8).bias)
    np.testing.assert_array_equal(held, np.asarray(env.heldout_tasks(8).bias))
    assert not np.array_equal(held, bias[:8])


def test_normalized_observation():
    obs = jnp.array([[1.2, -1.0, 6.0 * DEG, 1.5]])
    np.testing.assert_allclose(
        np.asarray(cartpole_sensor_env().normalize_observation(obs)),
        [[0.5, -1.0 / X_DOT_SCALE, 0.5, 1.5 / THETA_DOT_SCALE]],
        rtol=1e-6,
    )
    reference = cartpole_sensor_env(reference_observation=True).normalize_observation(obs)
    np.testing.assert_allclose(np.asarray(reference), [[0.25, -1.0, 0.25, -1.0]], rtol=1e-6)


def test_registry_and_hashing():
    default = envs.make("cartpole-sensor")
    assert isinstance(default.robot, CartpoleEnv) and not default.robot.reference_observation
    assert default.horizon == 500 and default.discount == 0.97
    assert (default.observation_size, default.action_size) == (4, 1)
    ref = envs.make("cartpole-sensor", reference_observation=True)
    assert ref.robot.reference_observation
    assert envs.make("cartpole-sensor", reference_observation=False) == default
    assert hash(cartpole_sensor_env()) == hash(default) and ref != default
    assert "cartpole-sensor" in envs.names()
    # a run's config carries the option in env_kwargs
    stored = TrainConfig.from_dict({"env": "cartpole-sensor", "env_kwargs": {"reference_observation": True}})
    assert stored.env_options == {"reference_observation": True}
    assert envs.make(stored.env, **stored.env_options) == ref


def test_rollout_records_true_state():
    env = cartpole_sensor_env()
    policy = GaussianPolicy(4, 1, preprocess=env.normalize_observation)
    params = policy.init(jax.random.key(0), 0.0)
    task = one_task(10.0)
    act = functools.partial(policy.act_with_noise, params)
    batch = jax.jit(lambda k: rollout_task(env, act, task, k, 8, 120))(jax.random.key(1))
    valid = np.asarray(batch.valid)
    theta = np.asarray(batch.info["theta"])
    assert theta.shape == (8, 120) and np.asarray(batch.info["x"]).shape == (8, 120)
    terminated = np.asarray(batch.terminated)
    assert terminated.sum() == 8  # a near-random policy fails within 120 steps, once per episode
    # the recorded angle is the true one: the reading is off by the bias
    np.testing.assert_allclose(
        np.asarray(batch.transitions.next_observations)[..., 2][valid], theta[valid] + 10.0 * DEG, atol=1e-6
    )
    alive_before_end = valid & ~terminated
    assert np.all(np.abs(theta[alive_before_end]) < THETA_LIMIT)
    rewards = np.asarray(batch.rewards)
    np.testing.assert_array_equal(rewards, alive_before_end.astype(np.float32))


def test_dynamics_is_gyms_update_order():
    # explicit Euler: positions advance with the old velocities
    out = np.asarray(dynamics(jnp.array([0.0, 1.0, 0.0, 2.0]), jnp.float32(0.0)))
    assert out[0] == pytest.approx(0.02) and out[2] == pytest.approx(0.04)


@pytest.mark.parametrize("algo", ["norml", "dr", "maml", "maml-offset", "maml-laf"])
def test_every_algorithms_cartpole_preset_builds_its_learner(algo):
    """Each algorithm's preset on the cartpole resolves and gives a training state of the env's
    sizes (shapes only: the golden trainings train norml and dr on it, and the learner is the
    same for every env)."""
    from norml.algorithms import ALGORITHMS
    from norml.learner import Hyperparams, MetaLearner
    from norml.presets import resolve_config

    config = resolve_config("cartpole-sensor", algo)
    learner = MetaLearner.from_config(config)
    state = jax.eval_shape(learner.init, jax.random.key(0), Hyperparams.from_config(config))
    env, algorithm = learner.env, ALGORITHMS[algo]
    mean = jax.eval_shape(learner.policy.mean, state.params["policy"], jnp.zeros(env.observation_size))
    assert mean.shape == (env.action_size,)
    switches = {"offset": algorithm.offset, "inner_lr": algorithm.adapts, "advantage": algorithm.learned_advantage}
    assert set(state.params) == {"policy", *(name for name, on in switches.items() if on)}
