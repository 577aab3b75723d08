"""Reward advantages: discounted returns-to-go minus a per-task linear feature baseline.

All functions take one task's arrays shaped [K, H, ...] with a validity mask, and are vmapped
over tasks by the caller. Returns are Monte-Carlo returns-to-go within each episode; the
baseline's time features let it account for the steps left before the time limit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def discounted_returns(rewards: jax.Array, valid: jax.Array, discount: float) -> jax.Array:
    """G_t = sum_{t' >= t} gamma^(t'-t) r_t' over the valid steps of each episode: [K, H]."""

    def backward(g_next, inputs):
        r, v = inputs
        g = jnp.where(v, r + discount * g_next, 0.0)
        return g, g

    # time-major scan from the last step back
    _, g = jax.lax.scan(backward, jnp.zeros(rewards.shape[:-1], rewards.dtype), (rewards.T, valid.T), reverse=True)
    return g.T


def baseline_features(x: jax.Array, horizon: int) -> jax.Array:
    """[s, s^2, s^3, t/H, (t/H)^2, (t/H)^3, 1] for observations x shaped [K, H, obs]."""
    k, h = x.shape[:2]
    t = jnp.broadcast_to((jnp.arange(h, dtype=x.dtype) / horizon)[None, :, None], (k, h, 1))
    return jnp.concatenate([x, x**2, x**3, t, t**2, t**3, jnp.ones_like(t)], axis=-1)


RIDGE_RETRY_FACTORS = (1e1, 1e2, 1e3, 1e4)


def fit_linear_baseline(
    features: jax.Array, targets: jax.Array, valid: jax.Array, ridge: float, whiten_targets: bool = False
) -> jax.Array:
    """Ridge regression of `targets` on `features` over the valid steps; returns predictions.

    The fit is on the same batch it corrects (as in the reference); with `whiten_targets` the
    targets are standardized before the fit and the predictions mapped back.
    """
    w = valid.astype(features.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    if whiten_targets:
        mean = jnp.sum(w * targets) / n
        std = jnp.sqrt(jnp.sum(w * (targets - mean) ** 2) / n) + 1e-8
        targets = (targets - mean) / std
    phi = features.reshape(-1, features.shape[-1])
    y = targets.reshape(-1)
    wf = w.reshape(-1)
    gram = (phi * wf[:, None]).T @ phi
    rhs = (phi * wf[:, None]).T @ y
    eye = jnp.eye(phi.shape[-1], dtype=phi.dtype)
    coef = jnp.linalg.solve(gram + ridge * eye, rhs)
    # In float32 a near-singular Gram matrix (condition ~1e9, e.g. cartpole batches whose episodes
    # all last the full horizon) makes the solve inf/NaN. As the reference's baseline does, retry
    # with the ridge x10, x100, ... and take the first finite fit; with none, no baseline (zeros).
    factors = jnp.asarray(RIDGE_RETRY_FACTORS, dtype=phi.dtype)[:, None, None]
    retries = jnp.linalg.solve(gram + ridge * factors * eye, rhs)
    finite = jnp.all(jnp.isfinite(retries), axis=-1)
    fallback = jnp.where(jnp.any(finite), retries[jnp.argmax(finite)], jnp.zeros_like(coef))
    coef = jnp.where(jnp.all(jnp.isfinite(coef)), coef, fallback)
    prediction = (features @ coef) * w
    if whiten_targets:
        prediction = (prediction * std + mean) * w
    return prediction


def reward_advantages(
    x: jax.Array,
    rewards: jax.Array,
    valid: jax.Array,
    discount: float,
    horizon: int,
    ridge: float,
    whiten_targets: bool = False,
) -> jax.Array:
    """A_t = G_t - b(s_t, t) for one task's batch (x: normalized observations)."""
    returns = discounted_returns(rewards, valid, discount)
    baseline = fit_linear_baseline(baseline_features(x, horizon), returns, valid, ridge, whiten_targets)
    return jax.lax.stop_gradient(jnp.where(valid, returns - baseline, 0.0))


def normalize_advantages(advantages: jax.Array, valid: jax.Array, eps: float = 1e-8) -> jax.Array:
    """Zero mean, unit standard deviation over the valid steps of one task."""
    w = valid.astype(advantages.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(w * advantages) / n
    std = jnp.sqrt(jnp.sum(w * (advantages - mean) ** 2) / n)
    return jnp.where(valid, (advantages - mean) / (std + eps), 0.0)
