"""Any MuJoCo robot as a functional env: an MJCF model plus a `RobotSpec` of JAX functions.

    spec = RobotSpec(name="hopper", xml=gymnasium_asset("hopper.xml"), frame_skip=4, nq=6, nv=6,
                     nu=3, observation_size=11, observe=..., reward=..., healthy=..., reset_noise=...)
    robot = MujocoRobot(spec, backend="auto")          # an Env whose task is unused
    family = perturb(robot, ObservationBias(2, 0.1))    # a task family (norml.envs.perturbations)

The robot clips the policy's action to [-1, 1] and sends it to the actuators as ctrl (a
perturbation in front of it changes the command first); each env step runs `frame_skip`
simulator substeps on one of the backends of `norml.envs.mujoco_backends` (mujoco-batch:
C MuJoCo with the float64 state carried losslessly; mjx). The spec's functions see float32
JAX values of the state after the step (`Transition`); `terminated = not healthy(...)`, and a
terminated episode is absorbing (no longer simulated). Reset: the model's qpos0 and zero qvel
under `reset_noise`, drawn in JAX from the reset key, so every backend starts from the same
states. Nothing imports MuJoCo before a model is needed (tracing a step).
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from norml.envs.base import Robot, StepResult, clip_action
from norml.envs.mujoco_backends import load_mjcf, make_backend, resolve_backend

Array = jax.Array


class Transition(NamedTuple):
    """What a spec's reward sees of one env step (float32; shapes of one simulation)."""

    qpos_before: Array  # (nq,)
    qpos: Array  # (nq,) after the step
    qvel: Array  # (nv,) after the step
    qpos_rate: Array  # (nq,) (qpos - qpos_before) / dt, computed at the simulator's precision
    action: Array  # (nu,) the command the actuators got: the clipped action, after any perturbation
    fields_before: dict[str, Array]  # the spec's MjData fields before the step (MjData's shapes)
    fields: dict[str, Array]  # ... and after it (derived fields lag one substep, as after mj_step)
    healthy: Array  # () bool: spec.healthy of the state after the step
    dt: float  # frame_skip * the model's timestep


@dataclass(frozen=True)
class RobotSpec:
    """A MuJoCo robot: its model, its sensors, its reward and when it has fallen.

    `xml` is the MJCF path, or a function returning it (so that finding it needs nothing at
    import time). nq, nv, nu and observation_size are stated, so that the env's sizes are known
    without loading MuJoCo; they are checked against the model when it is loaded, as is
    `timestep` when given. Functions (all JAX, one simulation, float32):

    * observe(qpos (nq,), qvel (nv,)) -> observation (observation_size,)
    * reward(Transition) -> (reward (), info: dict of scalars, the same keys every step)
    * healthy(qpos (nq,), qvel (nv,)) -> () bool; the step with an unhealthy result terminates
    * reset_noise(key, qpos0 (nq,), qvel0 (nv,)) -> (qpos, qvel) of a new episode

    `fields` names MjData fields the reward reads (`Transition.fields`); with
    `rne_post_constraint` they are read after mj_rnePostConstraint (cfrc_ext, as Gymnasium's envs).
    """

    name: str
    xml: str | Callable[[], str]
    frame_skip: int
    nq: int
    nv: int
    nu: int
    observation_size: int
    observe: Callable[[Array, Array], Array]
    reward: Callable[[Transition], tuple[Array, dict[str, Array]]]
    healthy: Callable[[Array, Array], Array]
    reset_noise: Callable[[Array, Array, Array], tuple[Array, Array]]
    horizon: int = 1000
    discount: float = 0.99
    fields: tuple[str, ...] = ()
    rne_post_constraint: bool = False
    timestep: float | None = None

    @property
    def xml_path(self) -> str:
        """The MJCF path (`xml`, called if it is a function)."""
        return self.xml if isinstance(self.xml, str) else self.xml()

    def load_model(self) -> Any:
        """The compiled MjModel (cached per path); raises RuntimeError if its sizes differ from the spec's."""
        model = load_mjcf(self.xml_path)
        sizes = (model.nq, model.nv, model.nu, model.na)
        if sizes != (self.nq, self.nv, self.nu, 0) or self.timestep not in (None, model.opt.timestep):
            raise RuntimeError(
                f"{self.name}: unexpected model at {self.xml_path}: (nq, nv, nu, na) = {sizes}, "
                f"timestep {model.opt.timestep}; the spec says ({self.nq}, {self.nv}, {self.nu}, 0), {self.timestep}"
            )
        return model


# ---------------------------------------------------------------------------- spec building blocks
def gymnasium_asset(filename: str) -> Callable[[], str]:
    """A function returning the path of one of Gymnasium's MuJoCo assets (found without importing it)."""
    return functools.partial(_gymnasium_asset, filename)


def _gymnasium_asset(filename: str) -> str:
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(f"{filename} is one of gymnasium's MuJoCo assets: pip install 'gymnasium[mujoco]'")
    return os.path.join(spec.submodule_search_locations[0], "envs", "mujoco", "assets", filename)


@dataclass(frozen=True)
class ResetNoise:
    """qpos0 + U(-scale, scale), and qvel0 + scale N(0, 1) or, with uniform_velocity, + U(-scale, scale).

    Called as reset_noise(key, qpos0 (nq,), qvel0 (nv,)) -> (qpos, qvel); the position noise
    comes from the first of split(key), the velocity noise from the second.
    """

    scale: float
    uniform_velocity: bool = False

    def __call__(self, key, qpos0, qvel0):
        pos_key, vel_key = jax.random.split(key)
        qpos = qpos0 + jax.random.uniform(pos_key, qpos0.shape, minval=-self.scale, maxval=self.scale)
        if self.uniform_velocity:
            return qpos, qvel0 + jax.random.uniform(vel_key, qvel0.shape, minval=-self.scale, maxval=self.scale)
        return qpos, qvel0 + self.scale * jax.random.normal(vel_key, qvel0.shape)


def UniformNormalNoise(scale: float) -> ResetNoise:  # noqa: N802  (reads as the noise rule it builds)
    """Gymnasium's HalfCheetah and Ant: qpos0 + U(-scale, scale), qvel0 + scale N(0, 1)."""
    return ResetNoise(scale)


def UniformNoise(scale: float) -> ResetNoise:  # noqa: N802
    """Gymnasium's Hopper and Walker2d: qpos0 + U(-scale, scale), qvel0 + U(-scale, scale)."""
    return ResetNoise(scale, uniform_velocity=True)


# ---------------------------------------------------------------------------- the robot
class RobotState(NamedTuple):
    """A MujocoRobot's env state: the simulator's state, whether the episode ended, the spec's fields."""

    sim: Any  # the backend's simulator state
    done: Array  # bool: the episode has terminated; the state is then absorbing
    fields: tuple[Array, ...] = ()  # the spec's MjData fields at this state (what the next step sees as before)


@dataclass(frozen=True, init=False, repr=False)
class MujocoRobot(Robot):
    """The robot of `spec` on `backend` ("auto", "mujoco-batch" or "mjx"); task-free (`task` is ignored).

    Cheap, hashable and comparable: the backend loads MuJoCo only when a step is traced. Equal
    (and hashed alike) when of the same class with the same (spec, resolved backend name, threads).
    """

    spec: RobotSpec
    backend_name: str
    threads: int
    # derived from the three above (not compared, hashed or shown): the backend object
    # (MujocoBatchBackend | MjxBackend) and the Env attributes
    backend: Any = field(compare=False, hash=False, repr=False)
    name: str = field(compare=False, hash=False, repr=False)
    observation_size: int = field(compare=False, hash=False, repr=False)
    action_size: int = field(compare=False, hash=False, repr=False)
    horizon: int = field(compare=False, hash=False, repr=False)
    discount: float = field(compare=False, hash=False, repr=False)

    def __init__(self, spec: RobotSpec, backend: str = "auto", threads: int = 0):
        backend_name, threads = resolve_backend(backend), int(threads)
        values = {
            "spec": spec,
            "backend_name": backend_name,
            "threads": threads,
            "backend": make_backend(spec, backend_name, threads),
            "name": spec.name,
            "observation_size": spec.observation_size,
            "action_size": spec.nu,
            "horizon": spec.horizon,
            "discount": spec.discount,
        }
        for key, value in values.items():
            object.__setattr__(self, key, value)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, backend={self.backend_name!r}, threads={self.threads})"

    def reset(self, key, task):
        """A new episode from `key`: (RobotState, observation (observation_size,))."""
        del task
        model = self.spec.load_model()
        qpos0 = jnp.asarray(model.qpos0, jnp.float32)
        qvel0 = jnp.zeros((self.spec.nv,), jnp.float32)
        qpos, qvel = self.spec.reset_noise(key, qpos0, qvel0)
        return self.reset_to(qpos, qvel)

    def reset_to(self, qpos: Array, qvel: Array) -> tuple[RobotState, Array]:
        """An episode from the exact state qpos (nq,), qvel (nv,) (float32)."""
        sim = self.backend.init_state(qpos, qvel)
        state = RobotState(sim, jnp.zeros((), bool), self.backend.forward(sim))
        return state, self.spec.observe(qpos, qvel)

    def step(self, state, action, task):
        """One env step: clip `action` (nu,) to [-1, 1], simulate, score. Returns a StepResult."""
        del task
        command = clip_action(action)
        out = self.backend.step(state.sim, command, state.done)
        healthy = self.spec.healthy(out.qpos, out.qvel)
        names = self.spec.fields
        transition = Transition(
            out.qpos_before,
            out.qpos,
            out.qvel,
            out.qpos_rate,
            command,
            dict(zip(names, state.fields, strict=True)),
            dict(zip(names, out.fields, strict=True)),
            healthy,
            self.dt,
        )
        reward, info = self.spec.reward(transition)
        terminated = jnp.logical_not(healthy)
        next_state = RobotState(out.state, state.done | terminated, out.fields)
        return StepResult(next_state, self.spec.observe(out.qpos, out.qvel), reward, terminated, info)

    @property
    def dt(self) -> float:
        """Seconds per env step: frame_skip * the model's timestep."""
        return self.spec.frame_skip * self.spec.load_model().opt.timestep

    def normalize_observation(self, observation):
        """The identity on `[..., obs]`: MuJoCo observations are unbounded (no range to scale by)."""
        return observation
