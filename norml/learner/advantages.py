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


RIDGE_FACTORS = (1.0, 1e1, 1e2, 1e3, 1e4)  # the ridge, then its retries


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """x = a^-1 b for a symmetric positive definite a [n, n], b [n], by Cholesky in plain JAX ops.

    Not jnp.linalg.solve: jaxlib >= 0.10's batched LAPACK kernels wait on sub-tasks in XLA's CPU
    thread pool from inside that pool, which can deadlock a vmapped training program on 2 cores
    (upstream: jax-ml/jax#36927). Float32 is accurate enough here: against a float64 lstsq
    reference the meta-gradient's cosine is >= 0.999 on point-sparse, cartpole and cheetah
    batches with Gram condition numbers up to 1e21 (scripts/diagnose_checkpoint.py). A matrix
    that is not positive definite in float32 gives NaN (the caller retries).
    """
    n = a.shape[-1]
    index = jnp.arange(n)

    def column(j, lower):  # column j of L, from the columns < j (row j of L is zero from j on)
        row = lower[j]
        d = jnp.sqrt(a[j, j] - row @ row)
        below = jnp.where(index > j, (a[:, j] - lower @ row) / d, 0.0)
        return lower.at[:, j].set(below.at[j].set(d))

    lower = jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))

    def forward(i, y):  # L y = b
        return y.at[i].set((b[i] - lower[i] @ y) / lower[i, i])

    def backward(k, x):  # L^T x = y, from the last row up
        i = n - 1 - k
        return x.at[i].set((y[i] - lower[:, i] @ x) / lower[i, i])

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))
    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


def fit_linear_baseline(
    features: jax.Array, targets: jax.Array, valid: jax.Array, ridge: float, whiten_targets: bool = False
) -> jax.Array:
    """Ridge regression of `targets` on `features` over the valid steps; returns predictions.

    `features` `[K, H, f]`, `targets` and `valid` `[K, H]`; returns the predictions `[K, H]`,
    zero where not valid.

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
    # In float32 a near-singular Gram matrix (condition ~1e9, e.g. cartpole batches whose episodes
    # all last the full horizon) makes the solve inf/NaN. As the reference's baseline does, retry
    # with the ridge x10, x100, ... and take the first finite fit; with none, no baseline (zeros).
    factors = jnp.asarray(RIDGE_FACTORS, dtype=phi.dtype)
    fits = jax.vmap(lambda f: solve_spd(gram + ridge * f * eye, rhs))(factors)
    finite = jnp.all(jnp.isfinite(fits), axis=-1)
    coef = jnp.where(jnp.any(finite), fits[jnp.argmax(finite)], jnp.zeros_like(rhs))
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
    """A_t = G_t - b(s_t, t) for one task's batch: `[K, H]`, zero where not valid, without gradient.

    `x` `[K, H, obs]` (normalized observations), `rewards` and `valid` `[K, H]`.
    """
    returns = discounted_returns(rewards, valid, discount)
    baseline = fit_linear_baseline(baseline_features(x, horizon), returns, valid, ridge, whiten_targets)
    return jax.lax.stop_gradient(jnp.where(valid, returns - baseline, 0.0))


def normalize_advantages(advantages: jax.Array, valid: jax.Array, eps: float = 1e-8) -> jax.Array:
    """Zero mean, unit standard deviation over the valid steps of one task: `[K, H]` -> `[K, H]`."""
    w = valid.astype(advantages.dtype)
    n = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(w * advantages) / n
    std = jnp.sqrt(jnp.sum(w * (advantages - mean) ** 2) / n)
    return jnp.where(valid, (advantages - mean) / (std + eps), 0.0)
