"""Gymnasium versions of the tasks, for use outside this package's training loop.

Each class wraps the functional JAX env's own `reset`/`step` (jitted once per env, run on the
CPU), so the dynamics have one source of truth; every value crossing the Gymnasium API is
converted to numpy or Python types. The action space is the policy's Box(-1, 1) (the JAX env
clips); observations are in physical units (before the networks' scaling); `truncated` turns
true at the env's horizon H; `info` reports the true state (which the biased sensor hides).
`render_mode="rgb_array"`: `render()` returns the current state drawn as a (H, W, 3) uint8 frame
(norml.envs.render): the point with its goal and trail, the cart and its pole.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from norml.envs.base import Env
from norml.envs.cartpole import HALF_LENGTH, TAU, THETA_LIMIT, X_LIMIT, CartpoleTask, cartpole_sensor_env
from norml.envs.perturbations import PerturbedEnv
from norml.envs.point import BOUND, GOAL, PointState, PointTask, point_env
from norml.envs.render import draw_cartpole, draw_point

RENDER_MODES = ["rgb_array"]


@functools.cache
def _compiled(env: Env):
    """(reset, step) of `env`, jitted once and shared by every instance (tasks are traced)."""
    return jax.jit(env.reset), jax.jit(env.step)


def _cpu():
    return jax.default_device(jax.devices("cpu")[0])


class _JaxTaskEnv(gymnasium.Env):
    """Common stepping of a functional env under one fixed task."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}

    def __init__(self, env: Env, task: Any, render_mode: str | None):
        check_render_mode(render_mode)
        self.render_mode = render_mode
        self._env = env
        self._task = task
        self._reset_fn, self._step_fn = _compiled(env)
        self._state = None
        self._steps = 0
        self.horizon = env.horizon
        self.action_space = spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)

    def _info(self, state) -> dict:
        raise NotImplementedError

    def _frame(self, state) -> np.ndarray:
        """The state drawn as a (H, W, 3) uint8 frame."""
        raise NotImplementedError

    def _record(self, state) -> None:
        """Called with every state reached (reset and step); a drawing's history hooks in here."""

    def _reset_to(self, value) -> tuple[Any, Any]:
        """(state, observation) for options["state"]; raises ValueError on a bad value."""
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._steps = 0
        with _cpu():
            if options is not None and options.get("state") is not None:
                self._state, observation = self._reset_to(options["state"])
            else:
                key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
                self._state, observation = self._reset_fn(key, self._task)
        self._record(self._state)
        return np.asarray(observation, np.float32), self._info(self._state)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32).reshape(self.action_space.shape)
        with _cpu():
            result = self._step_fn(self._state, action, self._task)
        self._state = result.state
        self._steps += 1
        self._record(result.state)
        return (
            np.asarray(result.observation, np.float32),
            float(result.reward),
            bool(result.terminated),
            self._steps >= self.horizon,
            self._info(result.state),
        )

    def render(self):
        """The current frame (H, W, 3) uint8 with render_mode="rgb_array"; None without a render mode."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        return self._frame(self._state)

    def task_outside_training(self) -> str | None:
        """Why this env's task lies outside its family's training tasks, naming their range, or
        None (see `norml.envs.Env.task_outside_training`)."""
        return self._env.task_outside_training(self._task)


def check_render_mode(render_mode: str | None) -> None:
    """Raises ValueError unless render_mode is None or one of RENDER_MODES."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode {render_mode!r} is not supported (None or one of {RENDER_MODES})")


class MovePointEnv(_JaxTaskEnv):
    """The point agent whose actions are rotated by `rotation` radians (shaped or sparse reward)."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}

    def __init__(self, rotation: float = 0.0, sparse: bool = False, render_mode: str | None = None):
        self.rotation = float(rotation)
        self.sparse = bool(sparse)
        super().__init__(point_env(sparse=self.sparse), PointTask(jnp.float32(self.rotation)), render_mode)
        self.observation_space = spaces.Box(-BOUND, BOUND, (2,), np.float32)
        self._trail: list[np.ndarray] = []

    def _record(self, state):
        if self._steps == 0:
            self._trail = []
        self._trail.append(np.asarray(state.position, np.float64))

    def _frame(self, state):
        return draw_point(state.position, GOAL, BOUND, trail=self._trail)

    def _reset_to(self, value):
        position = np.asarray(value, np.float32)
        if position.shape != (2,) or not np.all(np.abs(position) <= BOUND):
            raise ValueError(
                f"options['state'] must be a position of shape (2,) in [-{BOUND}, {BOUND}]^2, got {value!r}"
            )
        return PointState(jnp.asarray(position)), position  # the point env observes its position

    def _info(self, state):
        position = np.asarray(state.position, np.float64)
        return {"position": position, "distance": float(np.linalg.norm(position - np.asarray(GOAL)))}


class CartpoleSensorBiasEnv(_JaxTaskEnv):
    """The cartpole whose pole-angle reading is off by `bias` radians; force 10 * clip(a) N."""

    _env: PerturbedEnv
    metadata = {"render_modes": RENDER_MODES, "render_fps": round(1 / TAU)}

    def __init__(self, bias: float = 0.0, render_mode: str | None = None):
        self.bias = float(bias)
        super().__init__(cartpole_sensor_env(), CartpoleTask(jnp.float32(self.bias)), render_mode)
        # gym's CartPole bounds (twice the termination limits), the angle's widened by the bias
        high = np.array([2 * X_LIMIT, np.inf, 2 * THETA_LIMIT + abs(self.bias), np.inf], np.float32)
        self.observation_space = spaces.Box(-high, high, (4,), np.float32)

    def _frame(self, state):
        x, _, theta, _ = (float(v) for v in np.asarray(state.physics))
        return draw_cartpole(x, theta, X_LIMIT, 2 * HALF_LENGTH)

    def _reset_to(self, value):
        physics = np.asarray(value, np.float32)
        if physics.shape != (4,) or not np.all(np.isfinite(physics)):
            raise ValueError(f"options['state'] must be finite (x, x_dot, theta, theta_dot), got {value!r}")
        state, observation = self._env.robot.reset_to(physics)  # type: ignore[attr-defined]
        return state, self._env.perturbation.observation(observation, self._task)

    def _info(self, state):
        x, x_dot, theta, theta_dot = (float(v) for v in np.asarray(state.physics))
        return {"x": x, "x_dot": x_dot, "theta": theta, "theta_dot": theta_dot}
