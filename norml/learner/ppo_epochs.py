"""The outer update when it takes several Adam steps: PPO epochs x minibatches over tasks.

With one epoch and one minibatch (the reference, `MetaLearner.single_outer_step`) the
meta-iteration reuses its sampling pass instead; these functions serve every other setting.
They take the learner as their first argument and use its outer loss, optimizer and task axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from norml.learner import task_axis
from norml.networks import Params
from norml.rollouts import Batch

tree_map = jax.tree_util.tree_map


def update(learner, params: Params, opt_state, train: Batch, test: Batch, test_advantages: jax.Array, key: jax.Array):
    """`ppo_epochs` passes, each over `ppo_minibatches` random task subsets, one Adam step each.

    Data carry a leading task axis [M, ...]. Returns (params, opt_state, stats), with the outer
    loss and gradient norm of the first step (those of the parameters the iteration started from).
    """
    c = learner.config
    size = c.num_tasks // c.ppo_minibatches

    def minibatch_step(carry, indices):
        params, opt_state = carry
        if learner.task_axis is not None:
            loss, grads = sharded_minibatch_gradient(learner, params, train, test, test_advantages, indices)
        else:
            data = (train, test, test_advantages)
            if c.ppo_minibatches > 1:
                data = tree_map(lambda a: a[indices], data)
            loss, grads = jax.value_and_grad(learner.outer_loss)(params, *data)
        return learner.apply_gradients(params, opt_state, grads), (loss, optax.tree.norm(grads))

    def epoch(carry, key):
        order = jax.random.permutation(key, c.num_tasks) if c.ppo_minibatches > 1 else jnp.arange(c.num_tasks)
        return jax.lax.scan(minibatch_step, carry, order.reshape(c.ppo_minibatches, size))

    (params, opt_state), (losses, grad_norms) = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, c.ppo_epochs)
    )
    return params, opt_state, {"outer_loss": losses[0, 0], "grad_norm": grad_norms[0, 0]}


def sharded_minibatch_gradient(learner, params: Params, train: Batch, test: Batch, test_advantages, indices):
    """The outer loss and gradient of the minibatch `indices` (global task indices) when sharded.

    Each device weighs its own tasks by membership in the minibatch; psum adds the shards.
    """
    assert learner.task_axis is not None
    local = jax.tree_util.tree_leaves(test_advantages)[0].shape[0]
    weights = task_axis.membership(indices, local, learner.task_axis)

    def loss(p):
        losses = jax.vmap(learner.task_outer_loss, in_axes=(None, 0, 0, 0))(p, train, test, test_advantages)
        return jnp.sum(jnp.where(weights, losses, 0.0)) / indices.shape[0]

    value, grads = jax.value_and_grad(loss)(params)
    return task_axis.total((value, grads), learner.task_axis)
