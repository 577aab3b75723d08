"""Gymnasium's Ant-v5, Hopper-v5 and Walker2d-v5 as MuJoCo robots, and their task families.

Each robot is Gymnasium's v5 env with its default constants (read from gymnasium's
`envs/mujoco/{ant,hopper,walker2d}_v5.py`), on the backends of `norml.envs.mujoco_backends`;
the policy's action is clipped to [-1, 1] (every actuator's ctrlrange). H = 1000, discount 0.99.

* `ANT`: ant.xml, frame skip 5 (dt 0.05). Observation (27): qpos[2:] + qvel, i.e. Gymnasium's
  `include_cfrc_ext_in_observation=False` (the contact forces are not observed). Reward, as
  v5's default (which keeps the contact cost even when the forces are not observed):
  x velocity of the torso + 1 (healthy) - 0.5 ||a||^2 - 5e-4 ||clip(cfrc_ext, -1, 1)||^2; the
  torso's x velocity is the change of its body position `xpos` (which lags one substep, as in
  Gymnasium) over dt, and cfrc_ext is read after mj_rnePostConstraint. Healthy: the state is
  finite and 0.2 <= z <= 1.0. Reset: qpos0 + U(-0.1, 0.1), qvel0 + 0.1 N(0, 1).
* `HOPPER`: hopper.xml, frame skip 4 (dt 0.008). Observation (11): qpos[1:] + clip(qvel, -10,
  10). Reward: x velocity + 1 (healthy) - 1e-3 ||a||^2. Healthy: every entry of (qpos, qvel)[2:]
  within (-100, 100), z > 0.7 and the torso angle within (-0.2, 0.2). Reset: qpos0, qvel0 +
  U(-5e-3, 5e-3) each.
* `WALKER`: walker2d_v5.xml, frame skip 4. Observation (17): qpos[1:] + clip(qvel, -10, 10).
  Reward as the hopper's; healthy: 0.8 < z < 2.0 and the torso angle within (-1, 1). Reset as
  the hopper's.

Families (robot + perturbation, `norml.envs.perturbations`):

* `ant-swap`: the ant's legs 1 and 2 (front left, front right) exchange their actuators: hip_1
  <-> hip_2 and ankle_1 <-> ankle_2 (actuators 2 <-> 4, 3 <-> 5), in half the tasks.
* `hopper-swap`: the hopper's thigh and foot actuators (0 <-> 2) exchanged in half the tasks.
* `walker-swap`: the walker's right and left thigh actuators (0 <-> 3) exchanged in half the tasks.
* `hopper-sensor`, `walker-sensor`: the (right) thigh joint-angle sensor (observation entry 2)
  reads off by a bias from U(-10, 10) degrees; dynamics, reward and termination see the truth.
* `ant-reverse`, `hopper-reverse`, `walker-reverse`, `halfcheetah-reverse`: every actuator's
  command reversed (a motor driver's polarity) in half the tasks (`ActuatorSigns.all_reversed`).
  A state's good action on one task is its worst on the other, so one robust policy cannot do
  well on both: these families need adaptation. Held-out tasks: normal, reversed.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from norml.envs.mujoco_robot import (
    MujocoRobot,
    RobotSpec,
    Transition,
    UniformNoise,
    UniformNormalNoise,
    gymnasium_asset,
)
from norml.envs.perturbations import ActuatorPermutation, ActuatorSigns, ObservationBias, PerturbedEnv, perturb

HELDOUT_SEED = 20190514  # fixed: held-out tasks never depend on a run's seed
MAX_SENSOR_BIAS = 10.0 * math.pi / 180.0
THIGH_ANGLE = 2  # observation entry of the (right) thigh joint angle: qpos[3] of hopper and walker
ANT_SWAPPED_LEGS = ((2, 4), (3, 5))  # hip_1 <-> hip_2, ankle_1 <-> ankle_2
HOPPER_SWAPPED = ((0, 2),)  # thigh <-> foot
WALKER_SWAPPED = ((0, 3),)  # right thigh <-> left thigh

# Gymnasium v5 defaults
FORWARD_WEIGHT = 1.0
HEALTHY_REWARD = 1.0
ANT_CTRL_COST = 0.5
ANT_CONTACT_COST = 5e-4
ANT_CONTACT_RANGE = (-1.0, 1.0)
ANT_Z_RANGE = (0.2, 1.0)
ANT_TORSO = 1  # Gymnasium's main_body
PLANAR_CTRL_COST = 1e-3
PLANAR_VELOCITY_CLIP = 10.0
HOPPER_STATE_RANGE = (-100.0, 100.0)
HOPPER_Z_MIN = 0.7
HOPPER_ANGLE_RANGE = (-0.2, 0.2)
WALKER_Z_RANGE = (0.8, 2.0)
WALKER_ANGLE_RANGE = (-1.0, 1.0)


# ---------------------------------------------------------------------------- ant
def ant_observation(qpos, qvel):
    """qpos[2:] (13) and qvel (14): no root x/y position, no contact forces."""
    return jnp.concatenate([qpos[2:], qvel])


def ant_reward(t: Transition):
    """Torso x velocity + healthy reward - control cost - contact cost; info: the terms."""
    velocity = (t.fields["xpos"][ANT_TORSO, 0] - t.fields_before["xpos"][ANT_TORSO, 0]) / t.dt
    forward = FORWARD_WEIGHT * velocity
    healthy = HEALTHY_REWARD * t.healthy.astype(jnp.float32)
    ctrl = ANT_CTRL_COST * jnp.sum(jnp.square(t.action))
    contact = ANT_CONTACT_COST * jnp.sum(jnp.square(jnp.clip(t.fields["cfrc_ext"], *ANT_CONTACT_RANGE)))
    value = forward + healthy - (ctrl + contact)
    return value, {"forward_velocity": velocity, "contact_cost": contact}


def ant_healthy(qpos, qvel):
    """Finite state and the torso's height within [0.2, 1.0]."""
    finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
    return finite & (ANT_Z_RANGE[0] <= qpos[2]) & (qpos[2] <= ANT_Z_RANGE[1])


ANT = RobotSpec(
    name="ant",
    xml=gymnasium_asset("ant.xml"),
    frame_skip=5,
    nq=15,
    nv=14,
    nu=8,
    observation_size=27,
    observe=ant_observation,
    reward=ant_reward,
    healthy=ant_healthy,
    reset_noise=UniformNormalNoise(0.1),
    fields=("xpos", "cfrc_ext"),
    rne_post_constraint=True,
    timestep=0.01,
)


# ---------------------------------------------------------------------------- hopper and walker
def planar_observation(qpos, qvel):
    """qpos[1:] and clip(qvel, -10, 10): no root x position."""
    return jnp.concatenate([qpos[1:], jnp.clip(qvel, -PLANAR_VELOCITY_CLIP, PLANAR_VELOCITY_CLIP)])


def planar_reward(t: Transition):
    """x velocity + healthy reward - 1e-3 ||a||^2 (Hopper-v5, Walker2d-v5); info: the x velocity."""
    velocity = t.qpos_rate[0]
    healthy = HEALTHY_REWARD * t.healthy.astype(jnp.float32)
    value = FORWARD_WEIGHT * velocity + healthy - PLANAR_CTRL_COST * jnp.sum(jnp.square(t.action))
    return value, {"forward_velocity": velocity}


def _within(x, bounds):
    return (bounds[0] < x) & (x < bounds[1])


def hopper_healthy(qpos, qvel):
    """(qpos, qvel)[2:] within (-100, 100), z > 0.7, torso angle within (-0.2, 0.2)."""
    state = jnp.concatenate([qpos[2:], qvel])
    return jnp.all(_within(state, HOPPER_STATE_RANGE)) & (qpos[1] > HOPPER_Z_MIN) & _within(qpos[2], HOPPER_ANGLE_RANGE)


def walker_healthy(qpos, qvel):
    """z within (0.8, 2.0), torso angle within (-1, 1)."""
    del qvel
    return _within(qpos[1], WALKER_Z_RANGE) & _within(qpos[2], WALKER_ANGLE_RANGE)


def _planar(name: str, xml: str, nq: int, nu: int, healthy) -> RobotSpec:
    """Hopper-v5 / Walker2d-v5: frame skip 4 (timestep 0.002), planar observation and reward."""
    return RobotSpec(
        name=name,
        xml=gymnasium_asset(xml),
        frame_skip=4,
        nq=nq,
        nv=nq,
        nu=nu,
        observation_size=2 * nq - 1,
        observe=planar_observation,
        reward=planar_reward,
        healthy=healthy,
        reset_noise=UniformNoise(5e-3),
        timestep=0.002,
    )


HOPPER = _planar("hopper", "hopper.xml", 6, 3, hopper_healthy)
WALKER = _planar("walker2d", "walker2d_v5.xml", 9, 6, walker_healthy)
SPECS = {"ant": ANT, "hopper": HOPPER, "walker2d": WALKER}


# ---------------------------------------------------------------------------- the families
def robot(name: str, sim_backend: str = "auto", sim_threads: int = 0) -> MujocoRobot:
    """The robot "ant", "hopper" or "walker2d" on `sim_backend` (auto, mujoco-batch, mjx)."""
    return MujocoRobot(SPECS[name], sim_backend, sim_threads)


def ant_swap_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`ant-swap`: legs 1 and 2 exchange their actuators in half the tasks."""
    return perturb(robot("ant", sim_backend, sim_threads), ActuatorPermutation(ANT_SWAPPED_LEGS), "ant-swap")


def hopper_swap_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`hopper-swap`: thigh and foot actuators exchanged in half the tasks."""
    return perturb(robot("hopper", sim_backend, sim_threads), ActuatorPermutation(HOPPER_SWAPPED), "hopper-swap")


def walker_swap_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`walker-swap`: the two thigh actuators exchanged in half the tasks."""
    return perturb(robot("walker2d", sim_backend, sim_threads), ActuatorPermutation(WALKER_SWAPPED), "walker-swap")


def _sensor_env(name: str, family: str, sim_backend: str, sim_threads: int) -> PerturbedEnv:
    bias = ObservationBias(THIGH_ANGLE, MAX_SENSOR_BIAS)
    return perturb(robot(name, sim_backend, sim_threads), bias, family, HELDOUT_SEED)


def hopper_sensor_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`hopper-sensor`: the thigh angle reads off by U(-10, 10) degrees."""
    return _sensor_env("hopper", "hopper-sensor", sim_backend, sim_threads)


def walker_sensor_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`walker-sensor`: the right thigh angle reads off by U(-10, 10) degrees."""
    return _sensor_env("walker2d", "walker-sensor", sim_backend, sim_threads)


def reverse_env(name: str, sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`<robot>-reverse` for the robot "ant", "hopper", "walker2d" or "halfcheetah": every
    actuator reversed in half the tasks."""
    if name == "halfcheetah":
        from norml.envs.halfcheetah import HalfCheetah

        body: MujocoRobot = HalfCheetah(sim_backend, sim_threads)
    else:
        body = robot(name, sim_backend, sim_threads)
    family = "walker-reverse" if name == "walker2d" else f"{name}-reverse"
    return perturb(body, ActuatorSigns.all_reversed(body.action_size), family, HELDOUT_SEED)


def ant_reverse_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`ant-reverse`: all eight actuators reversed in half the tasks."""
    return reverse_env("ant", sim_backend, sim_threads)


def hopper_reverse_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`hopper-reverse`: all three actuators reversed in half the tasks."""
    return reverse_env("hopper", sim_backend, sim_threads)


def walker_reverse_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`walker-reverse`: all six actuators reversed in half the tasks."""
    return reverse_env("walker2d", sim_backend, sim_threads)


def halfcheetah_reverse_env(sim_backend: str = "auto", sim_threads: int = 0) -> PerturbedEnv:
    """`halfcheetah-reverse`: all six actuators reversed in half the tasks."""
    return reverse_env("halfcheetah", sim_backend, sim_threads)


__all__ = [
    "ANT",
    "HOPPER",
    "WALKER",
    "ant_reverse_env",
    "ant_swap_env",
    "halfcheetah_reverse_env",
    "hopper_reverse_env",
    "hopper_sensor_env",
    "hopper_swap_env",
    "reverse_env",
    "robot",
    "walker_reverse_env",
    "walker_sensor_env",
    "walker_swap_env",
]
