"""Returns, the linear feature baseline and advantage normalization against direct references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from norml.learner.advantages import (
    baseline_features,
    discounted_returns,
    fit_linear_baseline,
    normalize_advantages,
    reward_advantages,
    solve_spd,
)


def test_discounted_returns_match_a_python_loop_and_respect_the_mask():
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(4, 7)).astype(np.float32)
    lengths = np.array([7, 3, 1, 5])
    valid = np.arange(7)[None, :] < lengths[:, None]
    rewards = np.where(valid, rewards, 0.0)
    got = np.asarray(discounted_returns(jnp.asarray(rewards), jnp.asarray(valid), 0.9))
    for k in range(4):
        for t in range(7):
            expected = sum(0.9 ** (u - t) * rewards[k, u] for u in range(t, lengths[k])) if t < lengths[k] else 0.0
            np.testing.assert_allclose(got[k, t], expected, rtol=1e-5, atol=1e-6)


def test_baseline_features_are_the_references():
    x = jnp.arange(2 * 3 * 2, dtype=jnp.float32).reshape(2, 3, 2) / 10
    f = baseline_features(x, horizon=3)
    assert f.shape == (2, 3, 2 * 3 + 4)
    t = np.arange(3) / 3
    np.testing.assert_allclose(
        f[1, 2], [*x[1, 2], *x[1, 2] ** 2, *x[1, 2] ** 3, t[2], t[2] ** 2, t[2] ** 3, 1.0], rtol=1e-6
    )


@pytest.mark.slow
def test_linear_baseline_recovers_an_exactly_linear_target():
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        x = jnp.asarray(rng.uniform(-1, 1, (5, 8, 3)))
        features = baseline_features(x, horizon=8)
        coef = jnp.asarray(rng.normal(size=features.shape[-1]))
        targets = features @ coef
        valid = jnp.asarray(np.arange(8)[None, :] < np.array([8, 6, 8, 7, 5])[:, None])
        for whiten in (False, True):
            predicted = fit_linear_baseline(features, targets, valid, ridge=1e-10, whiten_targets=whiten)
            np.testing.assert_allclose(np.where(valid, predicted, 0), np.where(valid, targets, 0), atol=1e-6)
            assert float(jnp.max(jnp.abs(jnp.where(valid, 0.0, predicted)))) == 0.0


def test_reward_advantages_vanish_when_returns_are_linear_in_the_features():
    # reward 1 per step, no discount, fixed length: G_t = H - t is linear in t/H
    with jax.enable_x64(True):
        x = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (4, 6, 2)))
        valid = jnp.ones((4, 6), bool)
        adv = reward_advantages(x, jnp.ones((4, 6)), valid, discount=1.0, horizon=6, ridge=1e-10)
        np.testing.assert_allclose(adv, 0.0, atol=1e-6)


def test_normalized_advantages_have_zero_mean_unit_std_on_valid_steps():
    rng = np.random.default_rng(3)
    adv = jnp.asarray(rng.normal(3.0, 5.0, (6, 9)), jnp.float32)
    valid = jnp.asarray(rng.uniform(size=(6, 9)) < 0.7)
    out = np.asarray(normalize_advantages(adv, valid))
    v = np.asarray(valid)
    np.testing.assert_allclose(out[v].mean(), 0.0, atol=1e-5)
    np.testing.assert_allclose(out[v].std(), 1.0, atol=1e-4)
    np.testing.assert_array_equal(out[~v], 0.0)


def test_spd_solve_matches_numpy_in_float64():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for n in (1, 3, 16, 46):  # 46: the cheetah's 14 observations x 3 + 4 features
            m = rng.normal(size=(n, n))
            a, b = m @ m.T + 0.1 * np.eye(n), rng.normal(size=n)
            np.testing.assert_allclose(
                jax.jit(solve_spd)(jnp.asarray(a), jnp.asarray(b)), np.linalg.solve(a, b), rtol=1e-9, atol=1e-10
            )


def test_singular_gram_retries_a_larger_ridge_instead_of_returning_nan():
    # two identical feature columns of +-10 over 100 steps: the float32 Gram matrix is exactly
    # [[1e4, 1e4], [1e4, 1e4]], and at ridge 1e-6..1e-4 the Cholesky pivot rounds to 0 (NaN), as
    # happened to a vmapped cartpole MAML run at iteration 26; the fit must retry a larger ridge
    x = np.where(np.arange(100) % 2 == 0, 10.0, -10.0).astype(np.float32).reshape(4, 25, 1)
    features = jnp.asarray(np.concatenate([x, x, np.ones_like(x)], axis=-1))
    target = jnp.asarray(2.0 * x[..., 0] + 1.0)
    valid = jnp.ones((4, 25), bool)
    phi = features.reshape(-1, 3)
    plain = solve_spd(phi.T @ phi + 1e-6 * jnp.eye(3), phi.T @ target.reshape(-1))
    assert not np.any(np.isfinite(plain))
    fit = fit_linear_baseline(features, target, valid, ridge=1e-6)
    np.testing.assert_allclose(fit, target, atol=1e-4)  # the target is in the features' span
    # a zero feature column at ridge 0: no retry can solve it; no baseline at all, never NaN
    zero = jnp.asarray(np.concatenate([x, np.zeros_like(x)], axis=-1))
    assert np.all(np.asarray(fit_linear_baseline(zero, target, valid, ridge=0.0)) == 0.0)
