"""One held-out task of a family as the whole task distribution: what an oracle trains on.

An oracle is the reward-trained ceiling of adaptation: a policy trained with rewards on one task
alone. `SingleTaskEnv(family, index, count)` is `family` whose every training and held-out task
is `family.heldout_tasks(count)[index]`, so that an oracle's training and evaluation see exactly
the task that the family's held-out evaluation calls task `index` (config field `single_task`,
with `eval_tasks` as `count`).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from norml.envs.base import DelegatingEnv, Env

tree_map = jax.tree_util.tree_map


@dataclass(frozen=True)
class SingleTaskEnv(DelegatingEnv):
    """`family` restricted to its held-out task `index` of `count`."""

    family: Env
    index: int
    count: int

    def __post_init__(self):
        if not 0 <= self.index < self.count:
            raise ValueError(f"single task {self.index} is not one of the {self.count} held-out tasks (0-based)")

    @property
    def inner(self) -> Env:
        """The family."""
        return self.family

    @property
    def name(self) -> str:  # type: ignore[override]
        """The family's name."""
        return self.family.name

    def task(self):
        """The one task, without a leading axis."""
        return tree_map(lambda x: x[self.index], self.family.heldout_tasks(self.count))

    def _repeated(self, num_tasks: int):
        return tree_map(lambda x: jnp.broadcast_to(x, (num_tasks, *x.shape)), self.task())

    def sample_tasks(self, key, num_tasks):
        """The one task `num_tasks` times: every leaf `[num_tasks, ...]`."""
        del key
        return self._repeated(num_tasks)

    def heldout_tasks(self, num_tasks):
        """The one task `num_tasks` times: every leaf `[num_tasks, ...]`."""
        return self._repeated(num_tasks)

    def task_outside_training(self, task):
        leaves = zip(jax.tree_util.tree_leaves(task), jax.tree_util.tree_leaves(self.task()), strict=True)
        if all(np.allclose(np.asarray(a), np.asarray(b), atol=1e-6) for a, b in leaves):
            return None
        return f"it trains on held-out task {self.index} of {self.count} alone"

    def reset(self, key, task):
        """The family's `reset`: `(state, observation [obs])`."""
        return self.family.reset(key, task)

    def step(self, state, action, task):
        """The family's `step` for `action` `[act]`."""
        return self.family.step(state, action, task)

    def __getattr__(self, name: str):
        # the family's own extras (a MuJoCo family's backend, a cheetah's threads) pass through
        if name.startswith("__") or name in ("family", "index", "count", "inner"):
            raise AttributeError(name)
        return getattr(self.family, name)

    def __repr__(self) -> str:
        return f"SingleTaskEnv({self.family!r}, task {self.index} of {self.count})"
