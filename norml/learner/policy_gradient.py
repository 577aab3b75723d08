"""The inner step's policy gradient, with a Hessian-vector product as its VJP."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from norml.networks import Params

tree_map = jax.tree_util.tree_map


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def policy_gradient(loss, theta: Params, advantage_params: Params, data) -> Params:
    """grad_theta loss(theta, advantage_params, data): the inner step's policy gradient.

    Its VJP (the second-order path of the meta-gradient) is one forward-over-reverse
    Hessian-vector product of `loss` in (theta, advantage_params): for a cotangent v,
    d/d(theta, psi) [v . grad_theta L] = H [v, 0] by the symmetry of second derivatives. XLA
    runs this markedly faster than the default reverse-over-reverse VJP of the gradient.
    """
    return jax.grad(loss)(theta, advantage_params, data)


def _policy_gradient_fwd(loss, theta, advantage_params, data):
    return policy_gradient(loss, theta, advantage_params, data), (theta, advantage_params, data)


def _policy_gradient_bwd(loss, residuals, v):
    theta, advantage_params, data = residuals

    # tangent in theta only: psi's block of the HVP comes out of the same pass
    def full_gradient(t):
        return jax.grad(loss, argnums=(0, 1))(t, advantage_params, data)

    _, (h_theta, h_advantage) = jax.jvp(full_gradient, (theta,), (v,))
    return h_theta, h_advantage, tree_map(jnp.zeros_like, data)


policy_gradient.defvjp(_policy_gradient_fwd, _policy_gradient_bwd)
