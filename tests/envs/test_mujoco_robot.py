"""MuJoCo robots (norml.envs.mujoco_robot): the refactored cheetah and Gymnasium's v5 robots.

The mujoco-batch backend carries C MuJoCo's float64 state bit for bit, so its simulator state
must EQUAL Gymnasium's v5 env fed the same (perturbed) actions from the same start state;
observations are the float32 cast of Gymnasium's (plus the bias for the sensor families), and
rewards agree within float32 rounding (1e-5).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import norml  # noqa: F401  (registers the Gymnasium ids)
from norml import envs
from norml.envs import locomotion
from norml.envs.perturbations import BiasParams, PermutationParams

DATA = Path(__file__).parent / "data"
BIAS = 0.1  # radians, the sensor families' task in the step-for-step tests

# family, Gymnasium's env and its kwargs, the command the robot gets for the clipped action a
FAMILIES = {
    "ant-swap": ("Ant-v5", {"include_cfrc_ext_in_observation": False}, [0, 1, 4, 5, 2, 3, 6, 7]),
    "hopper-swap": ("Hopper-v5", {}, [2, 1, 0]),
    "walker-swap": ("Walker2d-v5", {}, [3, 1, 2, 0, 4, 5]),
    "hopper-sensor": ("Hopper-v5", {}, None),
    "walker-sensor": ("Walker2d-v5", {}, None),
}


@pytest.mark.slow
def test_cheetah_rollout_equals_the_pre_refactor_implementation(tmp_path, production_environment):
    # in a subprocess at norml's own optimization level, the reference's: 40 chaotic steps carry
    # another level's rounding of the random actions far past the tolerance
    script = Path(__file__).with_name("make_cheetah_reference.py")
    out = tmp_path / "now.npz"
    done = subprocess.run(
        [sys.executable, str(script), str(out)], env=production_environment, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    reference, now = np.load(DATA / "cheetah_reference.npz"), np.load(out)
    np.testing.assert_array_equal(now["terminated"], reference["terminated"])
    for name in ("initial_observation", "observation", "reward", "pitch", "forward_velocity"):
        # float32 rounding: the control cost now sums the permuted actions
        np.testing.assert_allclose(now[name], reference[name], rtol=1e-6, atol=1e-6, err_msg=name)


def family_task(name: str, perturbed: bool):
    if name.endswith("-swap"):
        return PermutationParams(jnp.float32(perturbed))
    return BiasParams(jnp.float32(BIAS if perturbed else 0.0))


@pytest.mark.parametrize("perturbed", [True, False])
@pytest.mark.parametrize("name", list(FAMILIES))
def test_family_matches_gymnasium_v5_step_for_step(name, perturbed, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an XML load may warn into MUJOCO_LOG.TXT in the cwd
    gym_id, gym_kwargs, order = FAMILIES[name]
    env = envs.make(name, sim_backend="mujoco-batch")
    task = family_task(name, perturbed)
    state, obs = env.reset(jax.random.key(3), task)
    qpos, qvel = env.robot.backend.decode(state.sim)
    gym_env = gymnasium.make(gym_id, **gym_kwargs).unwrapped
    gym_env.reset(seed=0)
    gym_env.set_state(qpos, qvel)  # the same initial state, exactly
    bias = np.zeros(env.observation_size)
    if name.endswith("-sensor") and perturbed:
        bias[locomotion.THIGH_ANGLE] = BIAS
    np.testing.assert_allclose(np.asarray(obs), gym_env._get_obs() + bias, rtol=1e-6, atol=1e-6)
    step = jax.jit(env.step)
    rng = np.random.default_rng(len(name) + perturbed)
    actions = (1.2 * rng.standard_normal((100, env.action_size))).astype(np.float32)  # some beyond [-1, 1]
    terminations = 0
    for t, action in enumerate(actions):
        result = step(state, jnp.asarray(action), task)
        state = result.state._replace(done=jnp.zeros((), bool))  # keep simulating past an episode end
        a = np.clip(action, -1.0, 1.0).astype(np.float64)
        if order is not None and perturbed:
            a = a[order]
        gym_obs, gym_reward, gym_terminated, _, _ = gym_env.step(a)
        qpos, qvel = env.robot.backend.decode(state.sim)
        np.testing.assert_array_equal(qpos, gym_env.data.qpos, err_msg=f"step {t}")
        np.testing.assert_array_equal(qvel, gym_env.data.qvel, err_msg=f"step {t}")
        np.testing.assert_allclose(
            np.asarray(result.observation), gym_obs + bias, rtol=1e-6, atol=1e-6, err_msg=f"step {t}"
        )
        np.testing.assert_allclose(float(result.reward), gym_reward, rtol=1e-5, atol=1e-5, err_msg=f"step {t}")
        assert bool(result.terminated) == gym_terminated, f"step {t}"
        terminations += gym_terminated
    if name.startswith("hopper"):
        assert terminations > 0  # random actions fell over: the unhealthy steps were compared too


def test_ant_contact_cost_enters_the_reward():
    env = envs.make("ant-swap", sim_backend="mujoco-batch")
    task = PermutationParams(jnp.float32(0.0))
    state, _ = env.reset(jax.random.key(0), task)
    step = jax.jit(env.step)
    costs = []
    for t in range(30):
        result = step(state, jnp.full((8,), 0.8 * (-1) ** (t // 5)), task)
        state = result.state
        costs.append(float(result.info["contact_cost"]))
    assert max(costs) > 0.0  # the legs touch the floor


ROBOTS = {
    "ant": ("Ant-v5", "normal"),
    "hopper": ("Hopper-v5", "uniform"),
    "walker2d": ("Walker2d-v5", "uniform"),
}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_reset_distribution_matches_gymnasium(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    gym_id, velocity_noise = ROBOTS[name]
    robot = locomotion.robot(name, "mujoco-batch")
    n = 2000
    states, obs = jax.vmap(robot.reset, in_axes=(0, None))(jax.random.split(jax.random.key(1), n), None)
    qpos, qvel = robot.backend.decode(states.sim)
    gym_env = gymnasium.make(gym_id).unwrapped
    gym_q, gym_v = [], []
    for seed in range(n):
        gym_env.reset(seed=seed)
        gym_q.append(gym_env.data.qpos.copy())
        gym_v.append(gym_env.data.qvel.copy())
    gym_q, gym_v = np.array(gym_q), np.array(gym_v)
    scale = gym_env._reset_noise_scale
    qpos0 = gym_env.init_qpos
    for ours, theirs, centre in ((qpos, gym_q, qpos0), (qvel, gym_v, np.zeros_like(qvel[0]))):
        assert ours.shape == theirs.shape
        # means within 5 standard errors of the noise, of the centre and of each other
        tolerance = 5 * scale / math.sqrt(n)
        np.testing.assert_allclose(ours.mean(0), centre, atol=tolerance)
        np.testing.assert_allclose(theirs.mean(0), centre, atol=tolerance)
        np.testing.assert_allclose(ours.std(0), theirs.std(0), rtol=0.1)
    # positions uniform within +-scale; velocities uniform (hopper, walker) or 0.1 N(0, 1) (ant)
    assert np.all(np.abs(qpos - qpos0) <= scale * (1 + 1e-6))
    assert np.abs(qpos - qpos0).max() > 0.95 * scale
    if velocity_noise == "uniform":
        assert np.all(np.abs(qvel) <= scale * (1 + 1e-6)) and np.abs(qvel).max() > 0.95 * scale
    else:
        assert np.abs(qvel).max() > 2.5 * scale  # normal tails
    first = robot.spec.observe(jnp.asarray(qpos[0], jnp.float32), jnp.asarray(qvel[0], jnp.float32))
    np.testing.assert_array_equal(np.asarray(obs)[0], np.asarray(first))


@pytest.mark.parametrize("name", ["ant-swap", "hopper-swap", "walker-swap"])
def test_swap_tasks_are_balanced_and_heldout_covers_both(name):
    env = envs.make(name)
    swaps = [np.asarray(env.sample_tasks(jax.random.key(s), 4).swap) for s in range(8)]
    assert all(sorted(s.tolist()) == [0.0, 0.0, 1.0, 1.0] for s in swaps)
    assert len({tuple(s) for s in swaps}) > 1  # the key shuffles the order
    assert np.asarray(env.heldout_tasks(2).swap).tolist() == [0.0, 1.0]
    order = FAMILIES[name][2]
    action = jnp.arange(env.action_size, dtype=jnp.float32) / 10
    swapped = env.perturbation.action(action, PermutationParams(jnp.float32(1.0)))
    np.testing.assert_array_equal(np.asarray(swapped), np.asarray(action)[order])
    assert envs.spec(name).defaults == {"num_tasks": 4, "rollouts_per_task": 20, "eval_tasks": 2}


@pytest.mark.parametrize("name", ["hopper-sensor", "walker-sensor"])
def test_sensor_tasks_are_thigh_angle_biases_within_10_degrees(name):
    env = envs.make(name)
    bias = np.asarray(env.sample_tasks(jax.random.key(0), 1000).bias)
    limit = 10 * math.pi / 180
    assert bias.shape == (1000,) and np.all(np.abs(bias) <= limit) and np.abs(bias).max() > 0.95 * limit
    assert abs(bias.mean()) < 0.05 * limit
    heldout = np.asarray(env.heldout_tasks(4).bias)
    np.testing.assert_array_equal(heldout, np.asarray(envs.make(name).heldout_tasks(4).bias))  # fixed
    assert env.perturbation.index == locomotion.THIGH_ANGLE == 2
    observation = jnp.zeros(env.observation_size)
    biased = np.asarray(env.perturbation.observation(observation, BiasParams(jnp.float32(0.1))))
    assert biased[2] == np.float32(0.1) and np.count_nonzero(biased) == 1


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # unbounded, as gymnasium's own
@pytest.mark.parametrize("gym_id", ["norml/HopperSwap-v0", "norml/WalkerSensor-v0", "norml/AntSwap-v0"])
def test_gymnasium_ids_run(gym_id):
    env = gymnasium.make(gym_id, env_kwargs={"sim_backend": "mujoco-batch"})
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert obs.shape == env.observation_space.shape and np.isfinite(reward)
    env.close()


def test_robots_are_cheap_hashable_and_do_not_import_mujoco():
    import subprocess

    code = (
        "import sys, norml; from norml import envs;"
        "a = envs.make('walker-swap'); b = envs.make('walker-swap');"
        "assert a == b and hash(a) == hash(b) and a != envs.make('walker-swap', sim_threads=2);"
        "assert (a.observation_size, a.action_size, a.horizon, a.discount) == (17, 6, 1000, 0.99);"
        "assert (envs.make('ant-swap').observation_size, envs.make('hopper-sensor').observation_size) == (27, 11);"
        "assert 'mujoco' not in sys.modules, 'mujoco imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# XLA's CPU backend at -O0: the MJX step compiles in half the time (minutes on 2 busy cores)
UNOPTIMIZED = {"xla_backend_optimization_level": 0}


@pytest.mark.slow
def test_mjx_backend_agrees_with_mujoco_batch_on_the_hopper_over_a_short_horizon():
    pytest.importorskip("mujoco.mjx")
    n, steps = 2, 10
    keys = jax.random.split(jax.random.key(0), n)
    actions = jax.random.uniform(jax.random.key(1), (steps, n, 3), minval=-1.2, maxval=1.2)

    def run(backend):
        robot = locomotion.robot("hopper", backend)

        def f(keys, actions):
            state, _ = jax.vmap(robot.reset, in_axes=(0, None))(keys, None)

            def body(state, action):
                r = jax.vmap(robot.step, in_axes=(0, 0, None))(state, action, None)
                return r.state, (r.observation, r.reward)

            return jax.lax.scan(body, state, actions)[1]

        return jax.device_get(jax.jit(f, compiler_options=UNOPTIMIZED)(keys, actions))

    (obs_b, rew_b), (obs_m, rew_m) = run("mujoco-batch"), run("mjx")
    np.testing.assert_allclose(obs_m, obs_b, atol=1e-3)
    np.testing.assert_allclose(rew_m, rew_b, atol=1e-3)


def test_an_mjx_robot_first_used_inside_a_trace_caches_concrete_arrays():
    """Training traces the env first in an eval_shape: the MJX model and data template cached
    there must be concrete arrays, not that trace's tracers, or the next compiled program fails
    (UnexpectedTracerError, or a program called with the wrong number of inputs)."""
    pytest.importorskip("mujoco.mjx")
    robot = locomotion.robot("hopper", "mjx")

    def one_step(key):
        state, _ = robot.reset(key, None)
        return robot.step(state, jnp.full((3,), 0.3), None).observation

    jax.eval_shape(one_step, jax.random.key(0))  # the first use, inside a trace
    _, model, template = robot.backend._mjx
    leaves = jax.tree_util.tree_leaves((model, template))
    assert leaves and not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)
