"""The Gaussian policy and the learned advantage network, and the rollout that acts through a policy callable."""

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml.envs.point import GOAL, PointMassEnv
from norml.networks import AdvantageNetwork, GaussianPolicy, apply_mlp
from norml.rollouts import rollout_task


def test_log_prob_is_the_diagonal_gaussian_density():
    policy = GaussianPolicy(3, 2, hidden=(5,))
    params = policy.init(jax.random.key(0), -0.3)
    params["log_std"] = jnp.array([-0.3, 0.4])
    x = jax.random.normal(jax.random.key(1), (7, 3))
    a = jax.random.normal(jax.random.key(2), (7, 2))
    mu = np.asarray(policy.mean(params, x))
    std = np.exp([-0.3, 0.4])
    expected = np.sum(-0.5 * ((np.asarray(a) - mu) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi), -1)
    np.testing.assert_allclose(policy.log_prob(params, x, a), expected, rtol=1e-5)


def test_sample_reports_the_log_prob_of_its_own_action():
    policy = GaussianPolicy(2, 2)
    params = policy.init(jax.random.key(0), 0.0)
    x = jax.random.normal(jax.random.key(1), (11, 2))
    action, log_prob = policy.sample(params, x, jax.random.key(3))
    np.testing.assert_allclose(log_prob, policy.log_prob(params, x, action), rtol=1e-5, atol=1e-5)


def test_log_std_is_per_dimension_by_default_and_shared_as_an_option():
    assert GaussianPolicy(4, 3).init(jax.random.key(0), 0.0)["log_std"].shape == (3,)
    shared = GaussianPolicy(4, 3, shared_log_std=True)
    params = shared.init(jax.random.key(0), 0.0)
    assert params["log_std"].shape == (1,)
    assert shared.log_std(params).shape == (3,)


def test_mlp_shapes_activation_and_init():
    policy = GaussianPolicy(2, 2, hidden=(50, 50))
    params = policy.init(jax.random.key(0), 0.0)
    assert [layer["w"].shape for layer in params["mean"]] == [(2, 50), (50, 50), (50, 2)]
    assert all(float(jnp.max(jnp.abs(layer["b"]))) == 0.0 for layer in params["mean"])
    assert float(jnp.max(jnp.abs(params["mean"][1]["w"]))) <= 0.2 + 1e-6  # truncated at 2 std
    layers = [{"w": jnp.eye(2) * -1.0, "b": jnp.zeros(2)}, {"w": jnp.eye(2), "b": jnp.ones(2)}]
    np.testing.assert_allclose(apply_mlp(layers, jnp.array([[1.0, -2.0]]), "relu"), [[1.0, 3.0]])


def test_advantage_network_reads_next_state_state_action():
    net = AdvantageNetwork(2, 2, hidden=(4,), activation="identity")
    params = net.init(jax.random.key(0))
    assert net.input_size == 6 and params[0]["w"].shape == (6, 4)
    x, a, xn = jnp.array([[1.0, 2.0]]), jnp.array([[3.0, 4.0]]), jnp.array([[5.0, 6.0]])
    w = params[0]["w"] @ params[1]["w"]  # identity activation: one linear map
    np.testing.assert_allclose(
        net(params, x, a, xn), (jnp.array([[5.0, 6.0, 1.0, 2.0, 3.0, 4.0]]) @ w)[:, 0], rtol=1e-5
    )


def test_advantage_network_delta_features_are_the_change_and_its_products_with_the_action():
    x, a, xn = jnp.array([[1.0, 2.0, 3.0]]), jnp.array([[-1.0, 4.0]]), jnp.array([[5.0, 3.0, 0.0]])
    delta = AdvantageNetwork(3, 2, hidden=(4,), inputs="delta")
    assert delta.input_size == 8
    np.testing.assert_array_equal(delta.features(x, a, xn), [[4.0, 1.0, -3.0, 1.0, 2.0, 3.0, -1.0, 4.0]])
    products = AdvantageNetwork(3, 2, hidden=(4,), inputs="delta_products", preprocess=_scale)
    assert products.input_size == 3 + 3 + 2 + 6
    features = np.asarray(products.features(x, a, xn))[0]
    d = (np.asarray(xn) - np.asarray(x))[0] / 4.0  # the change of the preprocessed observations
    np.testing.assert_allclose(features[:3], d)
    np.testing.assert_allclose(features[3:6], np.asarray(_scale(x))[0])
    np.testing.assert_allclose(features[6:8], [-1.0, 4.0])
    np.testing.assert_allclose(features[8:], np.outer([-1.0, 4.0], d).ravel())  # a_i * delta_j, row-major
    # batched leading axes give the same rows; the network reads exactly these features
    batch = products.features(jnp.tile(x, (2, 3, 1)), jnp.tile(a, (2, 3, 1)), jnp.tile(xn, (2, 3, 1)))
    assert batch.shape == (2, 3, products.input_size)
    np.testing.assert_allclose(batch[1, 2], features, rtol=1e-6)
    psi = products.init(jax.random.key(0))
    assert psi[0]["w"].shape == (14, 4)
    np.testing.assert_allclose(products(psi, x, a, xn), apply_mlp(psi, features[None], "relu")[:, 0], rtol=1e-6)
    with pytest.raises(ValueError, match="inputs must be one of"):
        AdvantageNetwork(3, 2, inputs="products")


def test_tanh_mean_squash_bounds_the_mean_to_the_action_box_and_keeps_the_density():
    plain = GaussianPolicy(2, 2, hidden=(4,), init_std=3.0)  # large weights: raw means far outside [-1, 1]
    squashed = GaussianPolicy(2, 2, hidden=(4,), init_std=3.0, mean_squash="tanh")
    params = plain.init(jax.random.key(0), 0.0)
    x = 5.0 * jax.random.normal(jax.random.key(1), (64, 2))
    raw = np.asarray(plain.mean(params, x))
    assert np.abs(raw).max() > 2.0
    np.testing.assert_allclose(squashed.mean(params, x), np.tanh(raw), rtol=1e-6)
    # the density is the Gaussian around the squashed mean (the action itself is not squashed)
    a = jax.random.normal(jax.random.key(2), (64, 2))
    std = np.exp(np.asarray(params["log_std"]))
    expected = np.sum(
        -0.5 * ((np.asarray(a) - np.tanh(raw)) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi), -1
    )
    np.testing.assert_allclose(squashed.log_prob(params, x, a), expected, rtol=1e-5)


def _scale(observation):
    return observation / 4.0 - 0.5


def test_preprocess_equals_the_plain_network_on_preprocessed_inputs():
    plain = GaussianPolicy(3, 2, hidden=(5,))
    scaled = GaussianPolicy(3, 2, hidden=(5,), preprocess=_scale)
    assert hash(scaled) == hash(GaussianPolicy(3, 2, hidden=(5,), preprocess=_scale))
    params = plain.init(jax.random.key(0), -0.3)
    # the parameters do not depend on the preprocessing (checkpoints load either way)
    same = jax.tree_util.tree_map(np.array_equal, params, scaled.init(jax.random.key(0), -0.3))
    assert all(jax.tree_util.tree_leaves(same))
    obs = 3.0 * jax.random.normal(jax.random.key(1), (7, 3))
    action, noise = jax.random.normal(jax.random.key(2), (2, 7, 2))
    np.testing.assert_array_equal(scaled.mean(params, obs), plain.mean(params, _scale(obs)))
    np.testing.assert_array_equal(scaled.log_prob(params, obs, action), plain.log_prob(params, _scale(obs), action))
    for got, want in zip(
        scaled.act_with_noise(params, obs, noise), plain.act_with_noise(params, _scale(obs), noise), strict=True
    ):
        np.testing.assert_array_equal(got, want)
    key = jax.random.key(3)
    for got, want in zip(scaled.sample(params, obs, key), plain.sample(params, _scale(obs), key), strict=True):
        np.testing.assert_array_equal(got, want)

    net, scaled_net = AdvantageNetwork(3, 2, hidden=(4,)), AdvantageNetwork(3, 2, hidden=(4,), preprocess=_scale)
    psi = net.init(jax.random.key(4))
    next_obs = 3.0 * jax.random.normal(jax.random.key(5), (7, 3))
    np.testing.assert_array_equal(
        scaled_net(psi, obs, action, next_obs), net(psi, _scale(obs), action, _scale(next_obs))
    )


def test_the_learners_networks_normalize_and_equal_configs_build_equal_learners(small_config):
    from norml.learner import MetaLearner

    config = small_config(algo="norml", env="cartpole-sensor")
    learner = MetaLearner.from_config(config)
    other = MetaLearner.from_config(config)
    # value equality (not the env object's identity): caches keyed on the policy are shared
    assert learner == other and hash(learner) == hash(other)
    obs = jnp.array([[1.2, -1.0, 0.1, 1.5]])
    np.testing.assert_array_equal(learner.policy.preprocess(obs), learner.env.normalize_observation(obs))
    np.testing.assert_array_equal(learner.advantage_net.preprocess(obs), learner.env.normalize_observation(obs))


@dataclass(frozen=True)
class _NoScalingPointMass(PointMassEnv):
    def normalize_observation(self, observation):
        raise AssertionError("the rollout must not scale observations: only the policy may")


def test_the_rollout_acts_only_through_the_given_policy_callable():
    env = _NoScalingPointMass()  # shaped: reward -||p' - goal||, p' = p + clip(a), no early end
    step = jnp.array([0.15, -0.05])
    seen = []

    def act(observation, noise):  # deterministic rollouts get zero noise: always `step`
        seen.append(observation.shape)
        return step + noise, jnp.full(observation.shape[:-1], -1.5)

    batch = rollout_task(env, act, env.sample_tasks(None, 1)[0], jax.random.key(0), 3, env.horizon, deterministic=True)
    assert seen == [(3, 2)]  # traced once, batched over the K rollouts
    t = np.arange(1, env.horizon + 1, dtype=np.float32)[:, None]
    positions = np.broadcast_to(t * np.asarray(step), (3, env.horizon, 2))  # p_t = t * step
    np.testing.assert_allclose(batch.transitions.next_observations, positions, rtol=1e-6)
    np.testing.assert_allclose(batch.transitions.observations[:, 1:], positions[:, :-1], rtol=1e-6)
    np.testing.assert_array_equal(batch.transitions.observations[:, 0], 0.0)
    np.testing.assert_array_equal(batch.transitions.actions, np.broadcast_to(step, (3, env.horizon, 2)))
    np.testing.assert_allclose(batch.rewards, -np.linalg.norm(positions - np.asarray(GOAL), axis=-1), rtol=1e-6)
    np.testing.assert_array_equal(batch.log_probs, -1.5)
    assert bool(np.all(batch.valid)) and not bool(np.any(batch.terminated))
    # stochastic rollouts pass the callable standard-normal noise, one draw per step and rollout
    noisy = rollout_task(env, act, env.sample_tasks(None, 1)[0], jax.random.key(0), 3, env.horizon)
    noise = np.asarray(noisy.transitions.actions) - np.asarray(step)
    assert noise.shape == (3, env.horizon, 2) and 0.5 < noise.std() < 1.5


def test_the_learner_builds_a_psi_on_the_configured_features(small_config):
    from norml.learner import MetaLearner

    config = small_config(algo="norml", env="point-shaped", advantage_inputs="delta_products")
    learner = MetaLearner.from_config(config)
    assert learner.advantage_net.inputs == "delta_products"
    assert learner.advantage_net.input_size == 2 + 2 + 2 + 2 * 2
    assert learner.advantage_net != MetaLearner.from_config(small_config(algo="norml")).advantage_net
