"""Frames for `render_mode="rgb_array"`: MuJoCo's offscreen renderer, and numpy drawings.

MuJoCo robots are drawn by `mujoco.Renderer` from a camera that tracks the robot's root body.
Rendering is headless: MuJoCo picks its OpenGL backend from MUJOCO_GL when it is imported.
When MUJOCO_GL is unset on Linux without a display (no DISPLAY or WAYLAND_DISPLAY), norml sets
MUJOCO_GL=egl (GPU or Mesa's software EGL, libEGL_mesa), since MuJoCo's own default, glfw,
needs a window system; set MUJOCO_GL=osmesa (libOSMesa) or glfw yourself to choose another.
A backend that cannot open a context raises RenderError, saying what to install or set.

The point agent and the cartpole are drawn with numpy alone (`draw_point`, `draw_cartpole`).
Every frame is a (height, width, 3) uint8 RGB array.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import numpy as np

from norml.errors import NormlError

DEFAULT_WIDTH, DEFAULT_HEIGHT = 480, 320
BACKGROUND = (245, 245, 240)
GOAL_COLOR = (40, 170, 60)
AGENT_COLOR = (220, 40, 40)
TRAIL_COLOR = (240, 170, 170)
CART_COLOR = (40, 70, 200)
POLE_COLOR = (200, 120, 30)
TRACK_COLOR = (90, 90, 90)


class RenderError(NormlError, RuntimeError):
    """No OpenGL backend could render a MuJoCo frame."""


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def choose_gl_backend() -> str:
    """The MUJOCO_GL MuJoCo renders with; sets MUJOCO_GL=egl when unset on a display-less Linux.

    If MuJoCo was already imported before the default was set, its OpenGL context module is
    reloaded so that the choice takes effect. Returns the value ("" = MuJoCo's default, glfw).
    """
    chosen = os.environ.get("MUJOCO_GL", "")
    if not chosen and sys.platform.startswith("linux") and not _has_display():
        chosen = os.environ["MUJOCO_GL"] = "egl"
        context_module = sys.modules.get("mujoco.rendering.classic.gl_context")
        if context_module is not None:  # imported while MUJOCO_GL was unset: it picked glfw
            importlib.reload(context_module)
    return chosen


def _gl_advice(backend: str) -> str:
    return (
        f"MuJoCo could not render offscreen with MUJOCO_GL={backend or '(unset: glfw)'}. Headless rendering "
        "needs MUJOCO_GL=egl (the EGL library: apt-get install libegl1 libgl1, Mesa's libegl-mesa0 without a "
        "GPU) or MUJOCO_GL=osmesa (apt-get install libosmesa6), set before MuJoCo is imported"
    )


class MujocoFrames:
    """Offscreen frames of one MjModel from a camera tracking its first body.

    `frame(qpos (nq,), qvel (nv,))` -> (height, width, 3) uint8. Raises RenderError when no
    OpenGL context opens, ValueError when the size exceeds the model's offscreen buffer.
    """

    def __init__(self, model: Any, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT):
        backend = choose_gl_backend()
        import mujoco

        limit = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if width > limit[0] or height > limit[1]:
            raise ValueError(f"frame {width}x{height} exceeds the model's offscreen buffer {limit[0]}x{limit[1]}")
        self._mujoco = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        try:
            self._renderer = mujoco.Renderer(model, height, width)
        except Exception as exc:  # each backend fails in its own way (ImportError, GL errors, ...)
            raise RenderError(f"{_gl_advice(backend)} ({type(exc).__name__}: {exc})") from None
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = 1 if model.nbody > 1 else 0
        self.camera.distance = 2.0 * _robot_size(model, self.data) + 1.0
        self.camera.elevation = -15.0
        self.camera.azimuth = 90.0  # from the side: the robots walk along +x

    def frame(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> np.ndarray:
        """The frame `(height, width, 3)` uint8 of the state qpos (nq,), qvel (nv,) (default zeros)."""
        self.data.qpos[:] = np.asarray(qpos, np.float64)
        self.data.qvel[:] = 0.0 if qvel is None else np.asarray(qvel, np.float64)
        self._mujoco.mj_forward(self.model, self.data)
        return self.frame_of(self.data)

    def frame_of(self, data: Any) -> np.ndarray:
        """The frame of an MjData already forwarded (its positions are current)."""
        self._renderer.update_scene(data, camera=self.camera)
        return np.array(self._renderer.render(), np.uint8)

    def close(self) -> None:
        """Free the renderer's OpenGL context."""
        self._renderer.close()


def _robot_size(model: Any, data: Any) -> float:
    """The largest extent (m) of the bodies at qpos0 (model.stat.extent counts the floor too)."""
    import mujoco

    mujoco.mj_forward(model, data)
    bodies = np.asarray(data.xpos[1:])
    return float(np.ptp(bodies, axis=0).max()) if len(bodies) > 1 else 1.0


# ---------------------------------------------------------------------------- numpy drawings
def _canvas(height: int, width: int) -> np.ndarray:
    image = np.empty((height, width, 3), np.uint8)
    image[:] = BACKGROUND
    return image


def _disc(image: np.ndarray, row: float, col: float, radius: float, color: tuple[int, int, int]) -> None:
    rows, cols = np.ogrid[: image.shape[0], : image.shape[1]]
    image[(rows - row) ** 2 + (cols - col) ** 2 <= radius**2] = color


def _segment(image: np.ndarray, start, end, thickness: float, color: tuple[int, int, int]) -> None:
    """A thick line from start (row, col) to end (row, col)."""
    rows, cols = np.ogrid[: image.shape[0], : image.shape[1]]
    (r0, c0), (r1, c1) = start, end
    dr, dc = r1 - r0, c1 - c0
    t = np.clip(((rows - r0) * dr + (cols - c0) * dc) / max(dr * dr + dc * dc, 1e-9), 0.0, 1.0)
    image[(rows - r0 - t * dr) ** 2 + (cols - c0 - t * dc) ** 2 <= (thickness / 2) ** 2] = color


def point_pixel(position, bound: float, size: int) -> tuple[float, float]:
    """(row, col) of a point (x, y) in [-bound, bound]^2 on a size x size image (y up)."""
    x, y = (float(v) for v in np.asarray(position, np.float64))
    scale = (size - 1) / (2 * bound)
    return (bound - y) * scale, (x + bound) * scale


def draw_point(position, goal, bound: float, trail=None, size: int = 256) -> np.ndarray:
    """The point agent: position (2,) as a red disc, goal (2,) as a green ring, and the trail
    (T, 2) of earlier positions, on the square [-bound, bound]^2. Returns (size, size, 3) uint8."""
    image = _canvas(size, size)
    radius = max(size / 64, 2.0)
    if trail is not None and len(trail) > 1:
        pixels = [point_pixel(p, bound, size) for p in trail]
        for start, end in zip(pixels[:-1], pixels[1:], strict=True):
            _segment(image, start, end, radius / 2, TRAIL_COLOR)
    goal_row, goal_col = point_pixel(goal, bound, size)
    _disc(image, goal_row, goal_col, 1.6 * radius, GOAL_COLOR)
    _disc(image, goal_row, goal_col, 1.0 * radius, BACKGROUND)
    _disc(image, *point_pixel(position, bound, size), radius, AGENT_COLOR)
    return image


def draw_cartpole(
    x: float, theta: float, x_limit: float, pole_length: float, width: int = 400, height: int = 240
) -> np.ndarray:
    """The cartpole: the cart at x (the track spans [-x_limit, x_limit] with a margin) and the pole
    at angle theta (radians from upright, positive clockwise as in gym), pole_length long.
    Returns (height, width, 3) uint8."""
    image = _canvas(height, width)
    scale = width / (2.4 * x_limit)  # track plus a margin on each side
    track_row = 0.75 * height
    _segment(image, (track_row, 0), (track_row, width - 1), 2, TRACK_COLOR)
    col = width / 2 + float(x) * scale
    cart_w, cart_h = 0.4 * scale, 0.25 * scale
    rows, cols = np.ogrid[:height, :width]
    inside = (np.abs(cols - col) <= cart_w / 2) & (rows >= track_row - cart_h) & (rows <= track_row)
    image[inside] = CART_COLOR
    pivot = (track_row - cart_h, col)
    tip = (pivot[0] - pole_length * scale * np.cos(theta), pivot[1] + pole_length * scale * np.sin(theta))
    _segment(image, pivot, tip, max(0.08 * scale, 2.0), POLE_COLOR)
    return image
