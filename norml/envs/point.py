"""The point agent with rotated actions (paper section 6).

The agent starts at (0, 0) and should reach (1, 0). Its action, a displacement in [-1, 1]^2, is
rotated by the task's unknown angle phi before it moves the agent; positions stay in [-2, 2]^2.
`point-shaped`: reward -||p' - goal||, H = 10, no early end.
`point-sparse`: reward -1 on every step (the reaching step too), the episode ends once
||p' - goal|| < 0.1, H = 100.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from norml.envs.base import Env, StepResult, clip_action

GOAL = (1.0, 0.0)
BOUND = 2.0
SPARSE_GOAL_RADIUS = 0.1
HELDOUT_SEED = 20190513  # fixed: held-out tasks never depend on a run's seed


class PointTask(NamedTuple):
    rotation: jax.Array  # radians


class PointState(NamedTuple):
    position: jax.Array  # (2,)


def rotate(vector: jax.Array, angle: jax.Array) -> jax.Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * vector[0] - s * vector[1], s * vector[0] + c * vector[1]])


class PointEnv(Env):
    observation_size = 2
    action_size = 2
    discount = 0.9

    def __init__(self, sparse: bool):
        self.sparse = bool(sparse)
        self.name = "point-sparse" if self.sparse else "point-shaped"
        self.horizon = 100 if self.sparse else 10

    def __hash__(self) -> int:
        return hash((type(self), self.sparse))

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other.sparse == self.sparse

    def sample_tasks(self, key, num_tasks):
        return PointTask(jax.random.uniform(key, (num_tasks,), minval=0.0, maxval=2 * jnp.pi))

    def heldout_tasks(self, num_tasks):
        return self.sample_tasks(jax.random.key(HELDOUT_SEED), num_tasks)

    def reset(self, key, task):
        del key, task  # the start is deterministic
        position = jnp.zeros(2)
        return PointState(position), position

    def step(self, state, action, task):
        move = rotate(clip_action(action), task.rotation)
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
        return observation / BOUND
