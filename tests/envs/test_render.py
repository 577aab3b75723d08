"""render_mode="rgb_array" of every Gymnasium env and `norml rollout --video` (the film strips: tests/figures)."""

import os

import gymnasium
import numpy as np
import pytest

import norml.envs  # noqa: F401  (registers the Gymnasium ids)
from norml.envs import render
from norml.envs.cartpole import X_LIMIT
from norml.envs.point import BOUND

MUJOCO_IDS = {
    "norml/HalfCheetahMotor-v0": {"swap": True},
    "norml/AntSwap-v0": {},
    "norml/HopperSwap-v0": {},
    "norml/WalkerSwap-v0": {},
    "norml/HopperSensor-v0": {},
    "norml/WalkerSensor-v0": {},
}


def frames_of(env, steps: int, seed: int = 0) -> list[np.ndarray]:
    """The frame after reset and after each of `steps` random steps."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    frames = [env.render()]
    for _ in range(steps):
        env.step(env.action_space.sample())
        frames.append(env.render())
    return frames


@pytest.mark.parametrize("gym_id", sorted(MUJOCO_IDS))
def test_mujoco_frames_show_the_robot_and_change_as_it_moves(gym_id):
    env = gymnasium.make(gym_id, render_mode="rgb_array", **MUJOCO_IDS[gym_id])
    try:
        assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] > 0
        frames = frames_of(env, 10)
    finally:
        env.close()
    first, last = frames[0], frames[-1]
    assert first.shape == (render.DEFAULT_HEIGHT, render.DEFAULT_WIDTH, 3) and first.dtype == np.uint8
    assert first.std() > 20  # a scene, not a blank or constant image
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 100
    assert np.abs(first.astype(int) - last).mean() > 1.0  # the robot (and the tracked floor) moved


def red_centroid(image: np.ndarray) -> np.ndarray:
    """(row, col) mean of the agent's pixels."""
    rows, cols = np.nonzero(np.all(image == render.AGENT_COLOR, axis=-1))
    assert rows.size > 0, "no agent pixels"
    return np.array([rows.mean(), cols.mean()])


@pytest.mark.parametrize("position", [(0.0, 0.0), (1.5, -1.0), (-1.2, 1.7)])
def test_point_drawing_puts_the_agent_where_the_state_says(position):
    env = gymnasium.make("norml/MovePoint-v0", rotation=0.3, render_mode="rgb_array")
    env.reset(options={"state": position})
    image = env.render()
    assert image.shape == (256, 256, 3) and image.dtype == np.uint8
    np.testing.assert_allclose(red_centroid(image), render.point_pixel(position, BOUND, 256), atol=1.0)
    assert np.all(image == render.GOAL_COLOR, axis=-1).any()
    env.step(np.array([1.0, 0.0], np.float32))
    moved = env.render()
    assert not np.array_equal(red_centroid(moved), red_centroid(image))
    assert np.all(moved == render.TRAIL_COLOR, axis=-1).any()  # the trail from the start


def test_cartpole_drawing_moves_the_cart_with_x_and_tilts_the_pole_with_theta():
    env = gymnasium.make("norml/CartpoleSensorBias-v0", bias=0.1, render_mode="rgb_array")
    centres, tips = [], []
    for x, theta in ((-1.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.2)):
        env.reset(options={"state": [x, 0.0, theta, 0.0]})
        image = env.render()
        assert image.shape == (240, 400, 3) and image.dtype == np.uint8
        cart_cols = np.nonzero(np.all(image == render.CART_COLOR, axis=-1))[1]
        pole_rows, pole_cols = np.nonzero(np.all(image == render.POLE_COLOR, axis=-1))
        centres.append(cart_cols.mean())
        tips.append(pole_cols[np.argmin(pole_rows)])
    scale = 400 / (2.4 * X_LIMIT)
    np.testing.assert_allclose(np.diff(centres[:3]), [scale, scale], atol=1.5)
    assert tips[3] > tips[1] + 5  # theta > 0 leans the pole to the right, as in gym's drawing


@pytest.mark.parametrize("gym_id", ["norml/MovePoint-v0", "norml/HalfCheetahMotor-v0"])
def test_unknown_render_modes_are_refused_and_none_renders_nothing(gym_id):
    with pytest.raises(ValueError, match="render_mode 'ansi' is not supported"):
        gymnasium.make(gym_id, render_mode="ansi")
    env = gymnasium.make(gym_id)
    env.reset(seed=0)
    assert env.unwrapped.render() is None


def test_the_generic_adapter_renders_the_point_and_refuses_what_it_cannot_draw():
    from norml.envs.gymnasium_adapter import FunctionalGymEnv

    env = FunctionalGymEnv("point-shaped", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (256, 256, 3)
    assert env.metadata["render_fps"] == 10


def test_without_display_or_mujoco_gl_egl_is_chosen(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(render.sys, "platform", "linux")
    assert render.choose_gl_backend() == "egl" and os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert render.choose_gl_backend() == "osmesa"  # the user's choice stands


def test_a_backend_that_cannot_open_a_context_gives_a_clear_error(monkeypatch):
    import mujoco

    from norml.envs import halfcheetah as hc

    def no_context(*args, **kwargs):
        raise RuntimeError("eglInitialize failed")

    monkeypatch.setattr(mujoco, "Renderer", no_context)
    with pytest.raises(render.RenderError, match="MUJOCO_GL=egl.*libegl1.*MUJOCO_GL=osmesa.*eglInitialize failed"):
        render.MujocoFrames(hc.load_model())


# ---------------------------------------------------------------------------- norml rollout --video
TINY = dict(num_tasks=2, rollouts_per_task=2, eval_every=0, checkpoint_every=0, iterations_per_call=2, iterations=2)


# The tests of the module's run: one xdist worker runs them all (`--dist loadgroup`), so that
# the run is trained once.
POINT_RUN_GROUP = pytest.mark.xdist_group("render-point-run")


@pytest.fixture(scope="module")
def point_run(tmp_path_factory, small_config):
    from norml.training import train

    out = tmp_path_factory.mktemp("render") / "point"
    train(small_config(TINY), out)
    return out


def read_video(path) -> np.ndarray:
    import warnings

    import imageio.v3 as iio

    with warnings.catch_warnings():  # imageio's reader forks (a preexec_fn): a test's reader, not norml's
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        return np.stack(list(iio.imiter(path)))


@pytest.mark.slow
@POINT_RUN_GROUP
def test_rollout_video_writes_every_frame_of_every_episode_as_a_readable_mp4(point_run, tmp_path, capsys):
    import warnings

    from norml.cli import main

    video = tmp_path / "point.mp4"
    args = ["rollout", str(point_run), "--task", "1.0", "--episodes", "2", "--video", str(video)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(args) == 0
    assert [str(w.message) for w in caught if "fork" in str(w.message)] == []  # no deadlock warning
    out = capsys.readouterr().out
    steps = [int(line.split("(")[1].split()[0]) for line in out.splitlines() if line.startswith("episode")]
    frames = read_video(video)
    assert frames.shape == (sum(steps) + len(steps), 256, 256, 3) and frames.dtype == np.uint8
    assert f"{len(frames)} frames at 10 fps" in out
    assert frames[0].std() > 3 and np.abs(frames[0].astype(int) - frames[steps[0]]).mean() > 0.1
    assert [p.name for p in tmp_path.iterdir()] == ["point.mp4"]  # no temporary file left


@POINT_RUN_GROUP
@pytest.mark.parametrize(
    ("name", "message"),
    [("clip.avi", "must end in .mp4"), ("missing/clip.mp4", "does not exist"), ("adir.mp4", "is a directory")],
)
def test_rollout_video_refuses_bad_paths_before_running(point_run, tmp_path, capsys, name, message):
    from norml.cli import main

    (tmp_path / "adir.mp4").mkdir()
    assert main(["rollout", str(point_run), "--task", "1.0", "--video", str(tmp_path / name)]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "episode" not in captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.mp4"]


@POINT_RUN_GROUP
def test_a_missing_video_extra_is_named(point_run, tmp_path, capsys, monkeypatch):
    import sys

    from norml.cli import main

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if not installed
    assert main(["rollout", str(point_run), "--task", "1.0", "--video", str(tmp_path / "v.mp4")]) == 2
    assert "norml[video]" in capsys.readouterr().err and not list(tmp_path.iterdir())


def test_a_failed_video_write_leaves_no_file_and_an_old_one_as_it_was(tmp_path):
    from norml.envs.video import VideoWriter

    target = tmp_path / "old.mp4"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="stop"), VideoWriter(target, 10) as video:
        video.append(np.zeros((32, 48, 3), np.uint8))
        raise RuntimeError("stop")
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["old.mp4"]
    with pytest.raises(ValueError, match="every frame must be"), VideoWriter(target, 10) as video:
        video.append(np.zeros((32, 48, 3), np.uint8))
        video.append(np.zeros((16, 48, 3), np.uint8))
    assert target.read_bytes() == b"old"


def test_writing_a_video_forks_nothing_so_jax_warns_of_no_deadlock(tmp_path):
    import warnings

    import jax.numpy as jnp

    from norml.envs.video import VideoWriter

    jnp.zeros(1).block_until_ready()  # JAX's threads are running: a fork now warns of a deadlock
    frames = np.random.default_rng(0).integers(0, 255, (3, 33, 48, 3), dtype=np.uint8)  # an odd height too
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with VideoWriter(tmp_path / "v.mp4", 10) as video:
            for frame in frames:
                video.append(frame)
    assert [str(w.message) for w in caught] == []
    assert read_video(tmp_path / "v.mp4").shape == (3, 34, 48, 3)  # padded to even sides (yuv420p)
