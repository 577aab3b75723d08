"""A custom task family in ~50 lines: a 2-D glider whose motors may be wired with the wrong sign.

The robot is written once as a functional env; the task family is that robot under a dynamics
perturbation from norml (here ActuatorGain: each motor's gain in [0.5, 1.5], its sign flipped
with probability 1/2). Registering it makes it usable everywhere, with no edit to norml:

    norml train --env examples.custom_env:glider-flipped --algo norml      # from the repo root
    python -m examples.train_custom_env                                    # the same, from Python

The registration's `defaults` hold hyperparameters that make NoRML adapt here (the field
defaults learn little): with them, the default 300 iterations (~16 s on 2 CPU cores) reach a
held-out return of -23.4 before adaptation and -7.6 after one reward-free inner step (seed 100;
seeds 0 and 1: -24.1 -> -8.5, -23.5 -> -7.5).
Flags, config files and `norml.train(..., field=value)` override them. Importing this module
also registers the Gymnasium env `gymnasium.make("examples/GliderFlipped-v0", task=[g0, g1])`
(the two motors' gains, negative = wired the wrong way round).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp

from norml import envs

GOAL = jnp.array([1.0, 0.5])


class GliderState(NamedTuple):
    position: jnp.ndarray  # (2,)


@dataclass(frozen=True)
class Glider(envs.Robot):
    """Moves by 0.2 x its (clipped) motor command per step; reward -||p - goal||; 20 steps."""

    speed: float = 0.2
    name = "glider"
    observation_size = 2
    action_size = 2
    horizon = 20
    discount = 0.95

    def reset(self, key, task):
        return GliderState(jnp.zeros(2)), jnp.zeros(2)

    def step(self, state, action, task):
        position = state.position + self.speed * jnp.clip(action, -1.5, 1.5)
        reward = -jnp.linalg.norm(position - GOAL)
        return envs.StepResult(GliderState(position), position, reward, jnp.zeros((), bool))

    def normalize_observation(self, observation):
        return observation / 2.0


def glider_flipped(speed: float = 0.2) -> envs.Env:
    """The family: motors with unknown gains and signs (4 sign patterns)."""
    return envs.perturb(Glider(speed), envs.ActuatorGain(2, low=0.5, high=1.5, flip=0.5), "glider-flipped", 7)


envs.register(
    "glider-flipped",
    glider_flipped,
    defaults={
        # the batch: 8 tasks x 10 rollouts per meta-iteration, 8 held-out tasks
        "num_tasks": 8,
        "rollouts_per_task": 10,
        "eval_tasks": 8,
        # hyperparameters found for NoRML on this family (any TrainConfig field may go here)
        "inner_lr_init": 1.0,
        "outer_lr": 3e-3,
        "log_std_init": -0.5,
        "iterations": 300,
    },
    gymnasium="examples/GliderFlipped-v0",
    description="2-D glider whose motors have unknown gains and signs",
)
