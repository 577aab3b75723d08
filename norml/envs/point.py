"""The point agent with rotated actions (paper section 6).

The agent starts at (0, 0) and should reach (1, 0). Its action, a displacement in [-1, 1]^2, is
rotated by the task's unknown angle phi before it moves the agent; positions stay in [-2, 2]^2.
`point-shaped`: reward -||p' - goal||, H = 10, no early end.
`point-sparse`: reward -1 on every step (the reaching step too), the episode ends once
||p' - goal|| < 0.1, H = 100.

The family is the robot `PointMassEnv` under the perturbation `ActionRotation`: the rotated
displacement (components up to sqrt(2)) moves the mass unclipped, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from norml.envs.base import Robot, StepResult
from norml.envs.perturbations import ActionRotation, PerturbedEnv, RotationParams, perturb

GOAL = (1.0, 0.0)
BOUND = 2.0
SPARSE_GOAL_RADIUS = 0.1
HELDOUT_SEED = 20190513  # fixed: held-out tasks never depend on a run's seed

PointTask = RotationParams  # the task: the action rotation in radians


class PointState(NamedTuple):
    """The point's state: its `position` `[2]`."""

    position: jax.Array  # (2,)


def rotate(vector: jax.Array, angle: jax.Array) -> jax.Array:
    """`vector` `[2]` rotated by `angle` (a scalar, radians)."""
    return ActionRotation().action(vector, RotationParams(angle))


@dataclass(frozen=True)
class PointMassEnv(Robot):
    """A point mass moved by its action, a displacement clipped to [-action_bound, action_bound]^2.

    `action_bound=None` takes the displacement as given (under a perturbation that already
    bounds it). Task-free: `task` is ignored.
    """

    sparse: bool = False
    action_bound: float | None = 1.0
    observation_size = 2
    action_size = 2
    discount = 0.9

    @property
    def name(self) -> str:  # type: ignore[override]
        """The family's name: "point-mass-sparse" or "point-mass-shaped"."""
        return "point-mass-sparse" if self.sparse else "point-mass-shaped"

    @property
    def horizon(self) -> int:  # type: ignore[override]
        """100 steps when sparse, 10 when shaped."""
        return 100 if self.sparse else 10

    def reset(self, key, task):
        """`(state, observation)` at the origin: the observation is the position `[2]`."""
        del key, task  # the start is deterministic
        position = jnp.zeros(2)
        return PointState(position), position

    def step(self, state, action, task):
        """Move by `action` `[2]` (clipped to the bound, if any) within [-2, 2]^2; observation: the position `[2]`."""
        del task
        move = action if self.action_bound is None else jnp.clip(action, -self.action_bound, self.action_bound)
        position = jnp.clip(state.position + move, -BOUND, BOUND)
        distance = jnp.linalg.norm(position - jnp.asarray(GOAL, position.dtype))
        if self.sparse:
            reward = -jnp.ones_like(distance)
            terminated = distance < SPARSE_GOAL_RADIUS
        else:
            reward = -distance
            terminated = jnp.zeros((), bool)
        return StepResult(PointState(position), position, reward, terminated)

    def normalize_observation(self, observation):
        """Positions `[..., 2]` divided by the bound 2."""
        return observation / BOUND


def point_env(sparse: bool) -> PerturbedEnv:
    """`point-sparse` or `point-shaped`: the point mass with actions rotated by U(0, 2 pi)."""
    robot = PointMassEnv(sparse=bool(sparse), action_bound=None)
    return perturb(robot, ActionRotation(), "point-sparse" if sparse else "point-shaped", HELDOUT_SEED)
