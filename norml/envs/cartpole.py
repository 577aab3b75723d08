"""Cartpole with a biased pole-angle sensor (paper section 7.1).

The dynamics are gym's classic CartPole (explicit Euler, the same constants and update order),
driven by a continuous force of 10 * clip(a, -1, 1) N. The task is an unknown bias b added to
the pole-angle reading only: the dynamics, the termination and the reward see the true angle.
Termination: |x| >= 2.4 m or |theta| >= 12 degrees; reward 1 per step while alive, 0 on the
failing step; H = 500 (so the best return is 500), discount 0.97.

The family is the robot `CartpoleEnv` under the perturbation `ObservationBias` of the angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from norml.envs.base import Robot, StepResult, clip_action
from norml.envs.perturbations import BiasParams, ObservationBias, PerturbedEnv, perturb

GRAVITY = 9.8
CART_MASS = 1.0
POLE_MASS = 0.1
HALF_LENGTH = 0.5  # gym's `length` is half the pole's length
TAU = 0.02
FORCE_MAG = 10.0
X_LIMIT = 2.4
THETA_LIMIT = 12.0 * math.pi / 180.0
RESET_RANGE = 0.05
MAX_BIAS = 10.0 * math.pi / 180.0
HELDOUT_SEED = 20190514  # fixed: held-out tasks never depend on a run's seed

# Network scaling of the velocities, which have no hard bounds: over 500 episodes of random
# (std 1) and of crudely stabilized policies, the largest magnitudes before failing were
# |x_dot| ~ 1.9 m/s and |theta_dot| ~ 2.5 rad/s, so these keep inputs within about [-1, 1].
X_DOT_SCALE = 2.0
THETA_DOT_SCALE = 3.0


CartpoleTask = BiasParams  # the task: the bias (radians) added to the observed pole angle
ANGLE = 2  # the pole angle's index in the observation


class CartpoleState(NamedTuple):
    """The cartpole's true state `physics` `[4]`: x, x_dot, theta, theta_dot."""

    physics: jax.Array  # (4,): x, x_dot, theta (true), theta_dot


def dynamics(physics: jax.Array, force: jax.Array) -> jax.Array:
    """One explicit-Euler step of gym's CartPole equations (positions advance on old velocities).

    `physics` `[4]` (x, x_dot, theta, theta_dot) and the scalar `force` in N -> the next `[4]`.
    """
    x, x_dot, theta, theta_dot = physics[0], physics[1], physics[2], physics[3]
    total_mass = CART_MASS + POLE_MASS
    pole_mass_length = POLE_MASS * HALF_LENGTH
    cos, sin = jnp.cos(theta), jnp.sin(theta)
    temp = (force + pole_mass_length * theta_dot**2 * sin) / total_mass
    theta_acc = (GRAVITY * sin - cos * temp) / (HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * cos**2 / total_mass))
    x_acc = temp - pole_mass_length * theta_acc * cos / total_mass
    return jnp.stack([x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc])


def failed(physics: jax.Array) -> jax.Array:
    """Whether the state `[4]` is past |x| >= 2.4 or |theta| >= 12 degrees: a bool scalar."""
    return (jnp.abs(physics[0]) >= X_LIMIT) | (jnp.abs(physics[2]) >= THETA_LIMIT)


@dataclass(frozen=True)
class CartpoleEnv(Robot):
    """gym's CartPole with a continuous force; observes its true state. Task-free (`task` is ignored).

    `reference_observation` reproduces the reference's network input (velocities read as -1).
    """

    reference_observation: bool = False
    name = "cartpole"
    observation_size = 4
    action_size = 1
    horizon = 500
    discount = 0.97

    def reset(self, key, task):
        """A start from U(-0.05, 0.05)^4: `(state, observation [4])`, the observation the true state."""
        del task
        physics = jax.random.uniform(key, (4,), minval=-RESET_RANGE, maxval=RESET_RANGE)
        return CartpoleState(physics), physics

    def reset_to(self, physics: jax.typing.ArrayLike) -> tuple[CartpoleState, jax.Array]:
        """An episode from an exact initial state (x, x_dot, theta, theta_dot)."""
        physics = jnp.asarray(physics, jnp.result_type(float))
        return CartpoleState(physics), physics

    def step(self, state, action, task):
        """Push with 10 * clip(action[0], -1, 1) N (`action` `[1]`); reward 1 while alive; `info` has `x`, `theta`."""
        del task
        force = FORCE_MAG * clip_action(jnp.reshape(action, (-1,))[0])
        physics = dynamics(state.physics, force)
        terminated = failed(physics)
        reward = jnp.where(terminated, 0.0, 1.0).astype(physics.dtype)
        info = {"x": physics[0], "theta": physics[2]}
        return StepResult(CartpoleState(physics), physics, reward, terminated, info)

    def normalize_observation(self, observation):
        """`[..., 4]` -> `[..., 4]`: (x/2.4, x_dot/2, theta/12 deg, theta_dot/3), or the reference's inputs."""
        x, x_dot, angle, theta_dot = (observation[..., i] for i in range(4))
        if self.reference_observation:
            # the reference's gym range normalization: x over [-4.8, 4.8], the angle over
            # [-24, 24] degrees; its velocity bounds were float32-max, which overflowed to -1
            minus_one = -jnp.ones_like(x)
            return jnp.stack([x / (2 * X_LIMIT), minus_one, angle / (2 * THETA_LIMIT), minus_one], axis=-1)
        # positions over their failure limits: the biased angle reads up to ~1.8 only near failing
        # under the largest bias; the reference's 24 degrees would halve the resolution near upright
        return jnp.stack([x / X_LIMIT, x_dot / X_DOT_SCALE, angle / THETA_LIMIT, theta_dot / THETA_DOT_SCALE], axis=-1)


def cartpole_sensor_env(reference_observation: bool = False) -> PerturbedEnv:
    """`cartpole-sensor`: the cartpole whose pole-angle sensor reads off by U(-10, 10) degrees."""
    robot = CartpoleEnv(reference_observation=bool(reference_observation))
    return perturb(robot, ObservationBias(ANGLE, MAX_BIAS), "cartpole-sensor", HELDOUT_SEED)
