"""A Gymnasium env for any registered functional env, under one task: the generic adapter.

Registering an env with `gymnasium="ns/Name-v0"` registers this class under that id, so
`gymnasium.make("ns/Name-v0", task=[...])` (and `norml rollout`) runs any env without a
hand-written Gymnasium class. The task is given as the flat list of its values in the order of
the task pytree's leaves (for a single-array task: its entries); without one, the env's first
held-out task is used. `render_mode="rgb_array"` draws MuJoCo robots with MuJoCo's offscreen
renderer and the point agent and the cartpole with numpy (norml.envs.render); other envs refuse it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from norml.envs.base import Env, Task
from norml.envs.cartpole import HALF_LENGTH, TAU, X_LIMIT, CartpoleEnv
from norml.envs.gymnasium_envs import _JaxTaskEnv, check_render_mode
from norml.envs.mujoco_robot import MujocoRobot
from norml.envs.perturbations import PerturbedEnv
from norml.envs.point import BOUND, GOAL, PointMassEnv
from norml.envs.registry import make
from norml.envs.render import MujocoFrames, draw_cartpole, draw_point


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


class _MujocoDrawer:
    """state -> frame of a MuJoCo robot; the renderer opens on the first frame."""

    def __init__(self, robot: MujocoRobot):
        self.robot = robot
        self.frames: MujocoFrames | None = None

    def __call__(self, state) -> np.ndarray:
        if self.frames is None:
            self.frames = MujocoFrames(self.robot.spec.load_model())
        backend = self.robot.backend
        if hasattr(backend, "decode"):  # mujoco-batch: the float64 state, carried as bits
            qpos, qvel = backend.decode(np.asarray(state.sim))
        else:  # mjx
            qpos, qvel = np.asarray(state.sim.qpos), np.asarray(state.sim.qvel)
        return self.frames.frame(qpos, qvel)

    def close(self) -> None:
        """Free the renderer, if one was opened."""
        if self.frames is not None:
            self.frames.close()
            self.frames = None


def frame_drawer(env: Env) -> tuple[Callable[[Any], np.ndarray], float] | None:
    """(state -> (H, W, 3) uint8 frame, frames per second) for `env`'s robot, or None if norml
    cannot draw it (only MuJoCo robots, the point agent and the cartpole)."""
    robot = env.robot if isinstance(env, PerturbedEnv) else env
    if isinstance(robot, MujocoRobot):
        return _MujocoDrawer(robot), 1.0 / robot.dt
    if isinstance(robot, PointMassEnv):
        return (lambda state: draw_point(state.position, GOAL, BOUND)), 10.0
    if isinstance(robot, CartpoleEnv):

        def draw_cart(state) -> np.ndarray:
            x, _, theta, _ = (float(v) for v in np.asarray(state.physics))
            return draw_cartpole(x, theta, X_LIMIT, 2 * HALF_LENGTH)

        return draw_cart, 1.0 / TAU
    return None


class FunctionalGymEnv(_JaxTaskEnv):
    """The registered env `env` (with `env_kwargs`) under one task, as a Gymnasium env."""

    def __init__(
        self,
        env: str,
        task: Sequence[float] | float | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ):
        check_render_mode(render_mode)
        functional = make(env, **dict(env_kwargs or {}))
        drawer = frame_drawer(functional)
        if render_mode is not None and drawer is None:
            raise ValueError(
                f"render_mode {render_mode!r}: norml cannot draw env {env!r} (no MuJoCo robot, point or cartpole)"
            )
        super().__init__(functional, task_from_values(functional, task), render_mode)
        self.observation_space = spaces.Box(-np.inf, np.inf, (functional.observation_size,), np.float32)
        self._drawer = drawer[0] if drawer else None
        if drawer is not None:
            self.metadata = {**self.metadata, "render_fps": round(drawer[1])}

    def _frame(self, state):
        assert self._drawer is not None  # the constructor refused a render mode without one
        return self._drawer(state)

    def close(self):
        """Free the drawer's renderer, if it has one."""
        closer = getattr(self._drawer, "close", None)
        if closer is not None:
            closer()
        super().close()

    def _reset_to(self, value):
        raise ValueError("options['state'] is not supported by the generic adapter; reset without it")

    def _info(self, state) -> dict:
        return {}
