"""Half cheetah with swapped hips (paper section 7.2): `halfcheetah-motor`.

Gymnasium's `half_cheetah.xml`, frame skip 5 (dt = 0.05 s). Observation (14): qpos[2:] and
qvel[2:] (pitch, six joint angles, pitch rate, six joint velocities). The policy's action is
clipped to [-1, 1]; when the task says swap, actions 0 (back thigh) and 3 (front thigh) are
exchanged before simulation. Reward = forward velocity - 0.05 ||a||^2 + 1 (a = the clipped
action); the episode ends when cos(pitch) < 0.8; H = 1000, discount 0.99. Reset noise as
gymnasium's HalfCheetah: qpos0 + U(-0.1, 0.1), qvel0 + 0.1 N(0, 1), drawn in JAX from the reset
key, so every backend starts from the same states.

The family is the robot `HalfCheetah` (a `norml.envs.mujoco_robot.MujocoRobot` of the spec
`CHEETAH`) under `ActuatorPermutation(((0, 3),))`. Simulation backends (env_kwargs
sim_backend, sim_threads; "auto" = mjx on an accelerator, else mujoco-batch) are those of
`norml.envs.mujoco_backends`. Nothing imports MuJoCo before a model is needed (tracing a step,
or a Gymnasium env made).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from norml.envs import mujoco_backends
from norml.envs.mujoco_robot import (
    MujocoRobot,
    RobotSpec,
    RobotState,
    Transition,
    UniformNormalNoise,
    gymnasium_asset,
)
from norml.envs.perturbations import ActuatorPermutation, PermutationParams, PerturbedEnv

FRAME_SKIP = 5
TIMESTEP = 0.01  # half_cheetah.xml's opt.timestep; checked when the model is loaded
DT = FRAME_SKIP * TIMESTEP
CTRL_COST = 0.05
ALIVE_BONUS = 1.0
MIN_COS_PITCH = 0.8
RESET_NOISE = 0.1
SWAPPED = (0, 3)  # back thigh, front thigh
HORIZON = 1000
DISCOUNT = 0.99
NQ = NV = 9
NU = 6
PITCH = 2  # qpos index of the root's rotation about y


def model_path() -> str:
    """gymnasium's half_cheetah.xml (found without importing gymnasium or MuJoCo)."""
    return gymnasium_asset("half_cheetah.xml")()


def observation(qpos, qvel):
    """qpos[2:] and qvel[2:] (jax or numpy, any batch shape): no root x/z position, no linear root velocity."""
    xp = jnp if isinstance(qpos, jax.Array) else np
    return xp.concatenate([qpos[..., 2:], qvel[..., 2:]], axis=-1)


def reward(t: Transition) -> tuple[jax.Array, dict[str, jax.Array]]:
    """forward velocity - 0.05 ||a||^2 + 1; info: pitch and forward velocity."""
    velocity = t.qpos_rate[0]
    value = velocity - CTRL_COST * jnp.sum(jnp.square(t.action), axis=-1) + ALIVE_BONUS
    return value, {"pitch": t.qpos[PITCH], "forward_velocity": velocity}


def healthy(qpos, qvel):
    """Upright enough: not cos(pitch) < 0.8."""
    del qvel
    return jnp.logical_not(jnp.cos(qpos[PITCH]) < MIN_COS_PITCH)


CHEETAH = RobotSpec(
    name="halfcheetah",
    xml=model_path,
    frame_skip=FRAME_SKIP,
    nq=NQ,
    nv=NV,
    nu=NU,
    observation_size=14,
    observe=observation,
    reward=reward,
    healthy=healthy,
    reset_noise=UniformNormalNoise(RESET_NOISE),
    horizon=HORIZON,
    discount=DISCOUNT,
    timestep=TIMESTEP,
)


def load_model():
    """The compiled MjModel of half_cheetah.xml; identical in every array to compiling it as gymnasium does."""
    return CHEETAH.load_model()


def swap_thighs(action, swap):
    """Exchange actions 0 and 3 where `swap` (jax or numpy; action (..., 6), swap (...))."""
    return ActuatorPermutation((SWAPPED,)).action(action, PermutationParams(swap))


class MujocoBatchBackend(mujoco_backends.MujocoBatchBackend):
    """The mujoco-batch backend, for the cheetah's model unless told another."""

    def __init__(self, threads: int = 0, spec: RobotSpec = CHEETAH):
        super().__init__(spec, threads)


class MjxBackend(mujoco_backends.MjxBackend):
    """The MJX backend, for the cheetah's model unless told another."""

    def __init__(self, spec: RobotSpec = CHEETAH):
        super().__init__(spec)


class HalfCheetah(MujocoRobot):
    """The half cheetah robot (no perturbation) on `backend` with `threads` (mujoco-batch)."""

    def __init__(self, backend: str = "auto", threads: int = 0):
        super().__init__(CHEETAH, backend, threads)


CheetahTask = PermutationParams  # swap: 1.0 (or True) = back and front thigh actions exchanged
CheetahState = RobotState  # (sim, done): the backend's simulator state, and the absorbing flag


class HalfCheetahMotorEnv(PerturbedEnv):
    """`halfcheetah-motor`: the HalfCheetah robot under ActuatorPermutation(((0, 3),)).

    Training tasks are half swapped, half normal, shuffled by the key (an odd one out swapped
    with probability 1/2); held-out tasks alternate normal, swapped, ...
    """

    def __init__(self, backend: str = "auto", threads: int = 0):
        super().__init__(HalfCheetah(backend, threads), ActuatorPermutation((SWAPPED,)), "halfcheetah-motor", 0)

    @property
    def backend(self):
        """The robot's backend object (MujocoBatchBackend or MjxBackend)."""
        return self.robot.backend  # type: ignore[attr-defined]

    @property
    def backend_name(self) -> str:
        """The robot's resolved backend name ("mujoco-batch" or "mjx")."""
        return self.robot.backend_name  # type: ignore[attr-defined]

    @property
    def threads(self) -> int:
        """The robot's backend threads setting."""
        return self.robot.threads  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        return f"HalfCheetahMotorEnv(backend={self.backend_name!r}, threads={self.threads})"


def make(sim_backend: str = "auto", sim_threads: int = 0) -> HalfCheetahMotorEnv:
    """The registry's factory (env_kwargs sim_backend and sim_threads)."""
    return HalfCheetahMotorEnv(sim_backend, sim_threads)


# ---------------------------------------------------------------------------- benchmark helper
def raw_batch_throughput(
    num_envs: int = 200, steps: int = 200, threads: int = 0, seed: int = 0, control_std: float | None = None
) -> float:
    """Env-steps/s of mujoco.batch.Batch alone: num_envs cheetahs, frame skip 5, random controls.

    No learning and no JAX: the ceiling for the mujoco-batch backend on this machine. Controls
    are U(-1, 1), or clip(control_std * N(0, 1)) when given. The cost of a step depends on the
    gait (contacts): a near-still cheetah (std 0.15, as an initial policy) simulates ~20 % slower
    than one driven by U(-1, 1), so compare with training at a matching control scale.
    """
    import mujoco.batch

    rng = np.random.default_rng(seed)
    batch = mujoco.batch.Batch(load_model(), num_envs, threads)
    batch.qpos[:] = rng.uniform(-RESET_NOISE, RESET_NOISE, (num_envs, NQ))
    batch.qvel[:] = RESET_NOISE * rng.standard_normal((num_envs, NV))
    if control_std is None:
        controls = rng.uniform(-1.0, 1.0, (steps, num_envs, NU))
    else:
        controls = np.clip(control_std * rng.standard_normal((steps, num_envs, NU)), -1.0, 1.0)
    batch.step(nstep=FRAME_SKIP)  # warm-up (thread pool, first touch)
    start = time.perf_counter()
    for t in range(steps):
        batch.ctrl[:] = controls[t]
        batch.step(nstep=FRAME_SKIP)
    return num_envs * steps / (time.perf_counter() - start)


__all__ = [
    "CHEETAH",
    "CheetahState",
    "CheetahTask",
    "HalfCheetah",
    "HalfCheetahMotorEnv",
    "MjxBackend",
    "MujocoBatchBackend",
    "load_model",
    "observation",
    "raw_batch_throughput",
    "swap_thighs",
]
