"""A Gymnasium env for any registered functional env, under one task: the generic adapter.

Registering an env with `gymnasium="ns/Name-v0"` registers this class under that id, so
`gymnasium.make("ns/Name-v0", task=[...])` (and `norml rollout`) runs any env without a
hand-written Gymnasium class. The task is given as the flat list of its values in the order of
the task pytree's leaves (for a single-array task: its entries); without one, the env's first
held-out task is used.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from norml.envs.base import Env, Task
from norml.envs.gymnasium_envs import _JaxTaskEnv
from norml.envs.registry import make


def task_from_values(env: Env, values: Sequence[float] | float | None) -> Task:
    """One task of `env` (no leading axis) from its flat values; None = the first held-out task.

    Raises ValueError when the number of values does not match the task's size.
    """
    template = jax.tree_util.tree_map(lambda leaf: leaf[0], env.heldout_tasks(1))
    if values is None:
        return template
    flat = np.atleast_1d(np.asarray(values, np.float64)).ravel()
    leaves, treedef = jax.tree_util.tree_flatten(template)
    sizes = [int(np.size(leaf)) for leaf in leaves]
    if flat.size != sum(sizes):
        raise ValueError(f"env {env.name!r} takes a task of {sum(sizes)} value(s), got {flat.size}: {flat.tolist()}")
    out, start = [], 0
    for leaf, size in zip(leaves, sizes, strict=True):
        out.append(jnp.asarray(flat[start : start + size].reshape(np.shape(leaf)), jnp.asarray(leaf).dtype))
        start += size
    return jax.tree_util.tree_unflatten(treedef, out)


class FunctionalGymEnv(_JaxTaskEnv):
    """The registered env `env` (with `env_kwargs`) under one task, as a Gymnasium env."""

    def __init__(
        self,
        env: str,
        task: Sequence[float] | float | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ):
        functional = make(env, **dict(env_kwargs or {}))
        super().__init__(functional, task_from_values(functional, task), render_mode)
        self.observation_space = spaces.Box(-np.inf, np.inf, (functional.observation_size,), np.float32)

    def _reset_to(self, value):
        raise ValueError("options['state'] is not supported by the generic adapter; reset without it")

    def _info(self, state) -> dict:
        return {}
