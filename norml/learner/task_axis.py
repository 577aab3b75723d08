"""Per-task work split over a mesh axis: slices, keys and reductions (inside `shard_map`).

Every function takes `axis`, the mesh axis name the tasks are sharded over, or None when they
are not (then it is the identity, or the plain reduction, and the program is unchanged). Shards
are equal: M tasks over T devices give each device M / T consecutive tasks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

tree_map = jax.tree_util.tree_map


def _shards(axis: str) -> int:
    return jax.lax.axis_size(axis)


def local_slice(tree, axis: str | None):
    """This device's consecutive slice of every leaf's leading task axis [M, ...] -> [M / T, ...]."""
    if axis is None:
        return tree
    shards, index = _shards(axis), jax.lax.axis_index(axis)

    def take(x):
        size = x.shape[0] // shards
        return jax.lax.dynamic_slice_in_dim(x, index * size, size)

    return tree_map(take, tree)


def local_keys(key: jax.Array, local_tasks: int, axis: str) -> jax.Array:
    """The keys [M / T] that `jax.random.split(key, M)` gives this device's tasks."""
    return local_slice(jax.random.split(key, local_tasks * _shards(axis)), axis)


def mean(tree, axis: str | None):
    """The mean over devices of per-device means: over equal shards, the mean over all tasks."""
    return tree if axis is None else jax.lax.pmean(tree, axis)


def total(tree, axis: str | None):
    """The sum over devices of per-device sums."""
    return tree if axis is None else jax.lax.psum(tree, axis)


def gather(x: jax.Array, axis: str | None) -> jax.Array:
    """Per-task values [M / T, ...] of every device, concatenated in task order: [M, ...]."""
    return x if axis is None else jax.lax.all_gather(x, axis, tiled=True)


def membership(indices: jax.Array, local_tasks: int, axis: str) -> jax.Array:
    """[M / T] bools: which of this device's tasks are among the global task `indices`."""
    first = jax.lax.axis_index(axis) * local_tasks
    return jnp.any((first + jnp.arange(local_tasks))[:, None] == indices[None, :], axis=1)
