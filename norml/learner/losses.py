"""Policy-gradient surrogates, each over one task's batch [K, H] with a validity mask.

Means run over the valid transitions of all K episodes of the task, as in the reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def masked_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """The mean of `x` over the entries where `valid` (both `[K, H]`, or any equal shapes): a scalar; 0 if none."""
    return jnp.sum(jnp.where(valid, x, 0.0)) / jnp.maximum(jnp.sum(valid), 1)


def inner_surrogate(log_probs: jax.Array, advantages: jax.Array, valid: jax.Array, form: str) -> jax.Array:
    """L_inner = -mean(A * w(log pi)), whose gradient is the policy gradient -mean(A grad log pi).

    `log_probs`, `advantages` and `valid` are one task's `[K, H]`; returns a scalar.

    form "logprob": w = log pi.
    form "ratio":   w = exp(log pi - sg(log pi)) (value 1, same gradient), the reference's PPO-ratio
                    form; its Hessian adds mean(A grad log pi grad log pi^T), a DiCE-like term.
    """
    if form == "ratio":
        weight = jnp.exp(log_probs - jax.lax.stop_gradient(log_probs))
    elif form == "logprob":
        weight = log_probs
    else:
        raise ValueError(f"unknown inner surrogate form {form!r}")
    return -masked_mean(weight * advantages, valid)


def ppo_clipped_surrogate(
    log_probs: jax.Array, old_log_probs: jax.Array, advantages: jax.Array, valid: jax.Array, clip: float
) -> jax.Array:
    """-mean(min(r A, clip(r, 1 - eps, 1 + eps) A)) with r = pi / pi_old (pi_old: the sampler).

    Every array is one task's `[K, H]` (`eps` = `clip`); returns a scalar.
    """
    ratio = jnp.exp(log_probs - old_log_probs)
    objective = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages)
    return -masked_mean(objective, valid)
