"""`norml/HalfCheetahMotor-v0`: the half cheetah with swapped hips as a Gymnasium env.

One MjData stepped with mj_step (the same model, frame skip, action swap, reward and
termination as the JAX env `halfcheetah-motor`, whose constants and helpers it shares); no JAX
on the step path. Observations are float64 physical values, as in Gymnasium's MuJoCo envs.
`truncated` turns true after 1000 steps; `terminated` when cos(pitch) < 0.8.
`reset(options={"qpos": (9,), "qvel": (9,)})` starts from that exact state (a missing one of the
two gets the usual reset noise). `render_mode="rgb_array"`: `render()` returns MuJoCo's offscreen
frame (H, W, 3) uint8 from a camera tracking the torso (headless: see norml.envs.render).
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from norml.envs import halfcheetah as hc
from norml.envs.render import MujocoFrames, choose_gl_backend

choose_gl_backend()  # before MuJoCo is imported: it reads MUJOCO_GL once
import mujoco  # noqa: E402


class HalfCheetahMotorEnv(gymnasium.Env):
    """Half cheetah whose back- and front-thigh actions are exchanged when `swap`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / hc.DT)}

    def __init__(self, swap: bool = False, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported (None or 'rgb_array')")
        self.render_mode = render_mode
        self.swap = bool(swap)
        self.horizon = hc.HORIZON
        self.dt = hc.DT
        self.model = hc.load_model()
        self.data = mujoco.MjData(self.model)
        self.action_space = spaces.Box(-1.0, 1.0, (hc.NU,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (14,), np.float64)
        self._steps = 0
        self._ready = False
        self._frames: MujocoFrames | None = None  # opened on the first render

    def task_outside_training(self) -> str | None:
        """None: swapped or not, the task is one of the family's two training tasks."""
        return None

    def _observe(self) -> np.ndarray:
        return hc.observation(self.data.qpos, self.data.qvel).astype(np.float64)

    def _info(self, x_velocity: float = 0.0) -> dict:
        pitch = float(self.data.qpos[hc.PITCH])
        return {
            "pitch": pitch,
            "forward_velocity": float(x_velocity),
            "x_position": float(self.data.qpos[0]),
            "z_position": float(self.data.qpos[1]),
        }

    @staticmethod
    def _vector(options: dict, name: str, size: int):
        value = options.get(name)
        if value is None:
            return None
        out = np.asarray(value, np.float64)
        if out.shape != (size,) or not np.all(np.isfinite(out)):
            raise ValueError(f"options[{name!r}] must be {size} finite values, got {value!r}")
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Gymnasium's reset: `(observation (14,), info)`; `options={"qpos": (9,), "qvel": (9,)}` sets the state."""
        super().reset(seed=seed)
        options = options or {}
        qpos = self._vector(options, "qpos", self.model.nq)
        qvel = self._vector(options, "qvel", self.model.nv)
        if qpos is None:
            qpos = self.model.qpos0 + self.np_random.uniform(-hc.RESET_NOISE, hc.RESET_NOISE, self.model.nq)
        if qvel is None:
            qvel = hc.RESET_NOISE * self.np_random.standard_normal(self.model.nv)
        mujoco.mj_resetData(self.model, self.data)  # also zeroes the solver warmstart
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        self._ready = True
        return self._observe(), self._info()

    def step(self, action):
        """Gymnasium's step for `action` (6,) in [-1, 1] (clipped): `(observation (14,), reward, terminated,
        truncated, info)`, `info` with the pitch, the forward velocity and the position."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(action, np.float64).reshape(hc.NU), -1.0, 1.0)
        x_before = self.data.qpos[0]
        self.data.ctrl[:] = hc.swap_thighs(a, self.swap)
        mujoco.mj_step(self.model, self.data, nstep=hc.FRAME_SKIP)
        x_velocity = (self.data.qpos[0] - x_before) / self.dt
        reward = x_velocity - hc.CTRL_COST * float(np.sum(a * a)) + hc.ALIVE_BONUS
        terminated = bool(np.cos(self.data.qpos[hc.PITCH]) < hc.MIN_COS_PITCH)
        self._steps += 1
        return self._observe(), float(reward), terminated, self._steps >= self.horizon, self._info(x_velocity)

    def render(self):
        """The current frame (H, W, 3) uint8 with render_mode="rgb_array"; None without a render mode."""
        if self.render_mode is None:
            return None
        if not self._ready:
            raise RuntimeError("call reset() before render()")
        if self._frames is None:
            self._frames = MujocoFrames(self.model)
        return self._frames.frame_of(self.data)

    def close(self):
        """Free the renderer, if one was opened."""
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        super().close()
