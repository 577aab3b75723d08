"""The Gymnasium envs: registration, the API checker, exact resets, closed-form steps."""

import math
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.envs.classic_control import CartPoleEnv
from gymnasium.utils.env_checker import check_env

import norml  # noqa: F401  (registers the norml/... ids)
from norml.gymnasium_registry import GYMNASIUM, register_gymnasium_envs

DEG = math.pi / 180
POINT = "norml/MovePoint-v0"
CARTPOLE = "norml/CartpoleSensorBias-v0"


def make(env_id, **kwargs):
    return gymnasium.make(env_id, **kwargs).unwrapped


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        (POINT, dict(rotation=0.7, sparse=False)),
        (POINT, dict(rotation=-2.0, sparse=True)),
        (CARTPOLE, dict(bias=8.0 * DEG)),
    ],
)
def test_check_env(env_id, kwargs):
    with warnings.catch_warnings():
        # the cartpole's velocities are unbounded; their infinite Box bounds are deliberate
        warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value is")
        check_env(make(env_id, **kwargs), skip_render_check=True)


def test_registration_is_idempotent_and_light():
    for env_id in (POINT, CARTPOLE):
        assert env_id in gymnasium.registry
    before = dict(gymnasium.registry)
    register_gymnasium_envs()
    register_gymnasium_envs()
    assert dict(gymnasium.registry) == before
    assert {spec.id for spec in GYMNASIUM.values()} <= set(gymnasium.registry)
    # `import norml` registers every built-in id without importing MuJoCo (or JAX)
    ids = sorted({spec.id for spec in GYMNASIUM.values()})
    code = (
        f"import sys, norml, gymnasium; assert all(i in gymnasium.registry for i in {ids!r}); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'jax')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_spaces_and_render_mode():
    point = make(POINT, rotation=0.0)
    assert point.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert point.observation_space == gymnasium.spaces.Box(-2.0, 2.0, (2,), np.float32)
    cart = make(CARTPOLE, bias=0.1)
    assert cart.action_space == gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert cart.observation_space.shape == (4,)
    assert cart.render_mode is None and cart.render() is None
    with pytest.raises(ValueError, match="render_mode"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's own warning about the unknown mode
        make(CARTPOLE, bias=0.0, render_mode="ansi")
    with pytest.raises(RuntimeError, match="reset"):
        make(POINT).step(np.zeros(2, np.float32))


def rotate(a, phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([c * a[0] - s * a[1], s * a[0] + c * a[1]])


@pytest.mark.parametrize("sparse", [False, True])
def test_point_closed_form(sparse):
    phi = 2.1
    env = make(POINT, rotation=phi, sparse=sparse)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    rng = np.random.default_rng(0)
    p = np.zeros(2)
    horizon = 100 if sparse else 10
    for t in range(1, horizon + 1):
        a = rng.uniform(-1.5, 1.5, 2)  # out-of-range actions are clipped to the box
        p = np.clip(p + rotate(np.clip(a, -1, 1), phi), -2, 2)
        obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
        np.testing.assert_allclose(obs, p, atol=1e-5)
        np.testing.assert_allclose(info["position"], p, atol=1e-5)
        distance = np.linalg.norm(p - [1.0, 0.0])
        assert reward == pytest.approx(-1.0 if sparse else -distance, abs=1e-5)
        assert terminated == (sparse and distance < 0.1)
        assert truncated == (t == horizon)
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        if terminated:
            break
        p = obs.astype(np.float64)  # follow the env's float32 state, not our float64 drift


def test_point_sparse_reaches_goal_and_reset_state():
    phi = 0.5
    env = make(POINT, rotation=phi, sparse=True)
    obs, info = env.reset(options={"state": [0.2, -0.3]})
    np.testing.assert_allclose(obs, [0.2, -0.3], atol=1e-7)
    np.testing.assert_allclose(info["position"], [0.2, -0.3], atol=1e-7)
    # the action that, once rotated by phi, moves straight to the goal
    a = rotate(np.array([0.8, 0.3]), -phi).astype(np.float32)
    obs, reward, terminated, truncated, info = env.step(a)
    np.testing.assert_allclose(obs, [1.0, 0.0], atol=1e-5)
    assert terminated and not truncated and reward == -1.0 and info["distance"] < 1e-5
    with pytest.raises(ValueError):
        env.reset(options={"state": [3.0, 0.0]})


def test_cartpole_reset_state_and_gymnasium_physics():
    bias = -7.0 * DEG
    env = make(CARTPOLE, bias=bias)
    start = np.array([0.3, -0.2, 0.05, 0.4])
    obs, info = env.reset(seed=1, options={"state": start})
    np.testing.assert_allclose(obs, start + [0, 0, bias, 0], atol=1e-7)
    np.testing.assert_allclose([info[k] for k in ("x", "x_dot", "theta", "theta_dot")], start, atol=1e-7)
    reference = CartPoleEnv()
    reference.reset(seed=0)
    reference.state = start.copy()
    rng = np.random.default_rng(2)
    for _ in range(30):
        a = rng.uniform(-0.3, 0.3)
        reference.force_mag = abs(10.0 * a)
        _, _, ref_done, _, _ = reference.step(1 if a > 0 else 0)
        obs, reward, terminated, truncated, info = env.step(np.array([a], np.float32))
        true = np.array([info[k] for k in ("x", "x_dot", "theta", "theta_dot")])
        np.testing.assert_allclose(true, reference.state, atol=1e-4, rtol=1e-4)
        np.testing.assert_allclose(obs, true + [0, 0, bias, 0], atol=1e-6)
        assert terminated == ref_done and reward == (0.0 if terminated else 1.0)
        if terminated:
            break


def test_cartpole_seeded_reset_and_truncation():
    env = make(CARTPOLE, bias=0.1)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.abs(a - [0, 0, 0.1, 0]) <= 0.05 + 1e-6)
    # the upright rest state is an equilibrium: no force keeps it there until the time limit
    env.reset(options={"state": np.zeros(4)})
    for t in range(1, 501):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        assert reward == 1.0 and not terminated
        assert truncated == (t == 500)
    assert info["theta"] == 0.0 and obs[2] == pytest.approx(0.1)


def test_cartpole_clips_the_force():
    env = make(CARTPOLE, bias=0.0)
    env.reset(options={"state": np.zeros(4)})
    big = env.step(np.array([7.0], np.float32))[0]
    env.reset(options={"state": np.zeros(4)})
    unit = env.step(np.array([1.0], np.float32))[0]
    np.testing.assert_array_equal(big, unit)
    assert unit[1] > 0  # +1 pushes the cart to +x
