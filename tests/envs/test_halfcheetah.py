"""halfcheetah-motor: the JAX env's backends against independent MuJoCo references.

Tolerances: the mujoco-batch backend carries C MuJoCo's float64 state bit for bit, so its
state must EQUAL gymnasium's / a plain MjData's; only values crossing into JAX are float32
(observations exactly the float32 cast of the float64 state, rewards within 1e-5 relative).
MJX runs in float32 with its own solver: observations within 1e-3 over 10 env steps
(measured ~1e-4; the gap grows to ~1e-2 by 20 steps, as chaotic contacts amplify it).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import gymnasium
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import norml  # noqa: F401  (registers the Gymnasium ids)
from norml import envs
from norml.envs import halfcheetah as hc
from norml.envs import mujoco_backends
from norml.networks import GaussianPolicy
from norml.rollouts import rollout_tasks


def decoded(state) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) float64 from a mujoco-batch env state."""
    lay = hc.MujocoBatchBackend().layout
    row = mujoco_backends.f64_bits_to_numpy(np.asarray(state.sim))
    return row[..., lay.qpos : lay.qpos + hc.NQ], row[..., lay.qvel : lay.qvel + hc.NV]


def reference_reward(x_velocity, action):
    a = np.clip(action, -1.0, 1.0)
    return x_velocity - 0.05 * np.sum(np.square(a)) + 1.0


@pytest.fixture(scope="module")
def batch_env():
    return hc.HalfCheetahMotorEnv("mujoco-batch")


@pytest.mark.parametrize("swap", [0.0, 1.0])
def test_matches_gymnasium_halfcheetah_v5_with_manually_swapped_actions(batch_env, swap, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # gymnasium's XML load warns into MUJOCO_LOG.TXT in the cwd
    task = hc.CheetahTask(jnp.float32(swap))
    state, obs = batch_env.reset(jax.random.key(7), task)
    qpos, qvel = decoded(state)
    gym_env = gymnasium.make("HalfCheetah-v5").unwrapped
    gym_env.reset(seed=0)
    gym_env.set_state(qpos, qvel)  # the same initial state, exactly
    step = jax.jit(batch_env.step)
    rng = np.random.default_rng(int(swap))
    actions = (1.3 * rng.standard_normal((300, 6))).astype(np.float32)  # some beyond [-1, 1]
    for t, action in enumerate(actions):
        result = step(state, jnp.asarray(action), task)
        state = result.state._replace(done=jnp.zeros((), bool))  # keep simulating past an episode end
        a = np.clip(action, -1.0, 1.0).astype(np.float64)
        if swap:
            a[[0, 3]] = a[[3, 0]]
        gym_obs, _, _, _, info = gym_env.step(a)
        gq, gv = gym_env.data.qpos, gym_env.data.qvel
        qpos, qvel = decoded(state)
        np.testing.assert_array_equal(qpos, gq, err_msg=f"step {t}")
        np.testing.assert_array_equal(qvel, gv, err_msg=f"step {t}")
        # gymnasium's observation is qpos[1:] + qvel: ours is its [1:8] and [10:17]
        expected_obs = np.concatenate([gym_obs[1:8], gym_obs[10:17]])
        np.testing.assert_array_equal(np.asarray(result.observation), expected_obs.astype(np.float32))
        np.testing.assert_allclose(
            float(result.reward), reference_reward(info["x_velocity"], action), rtol=1e-5, atol=1e-5
        )
        np.testing.assert_allclose(float(result.info["forward_velocity"]), info["x_velocity"], rtol=1e-6, atol=1e-6)
        assert float(result.info["pitch"]) == np.float32(gq[2])
        assert bool(result.terminated) == bool(np.cos(gq[2]) < 0.8)


class GridResetCheetah(hc.HalfCheetahMotorEnv):
    """Starts on a 2^-12 grid (integers times a power of two): exact in any XLA fusion.

    The real reset's float32 noise can differ by an ulp between an eager call and the same
    code fused into the jitted rollout, which would keep a replay from starting bit-equal.
    """

    @staticmethod
    def start(key):
        q = jax.random.randint(key, (2, 9), -400, 401).astype(jnp.float32) * 2.0**-12
        return q[0], q[1]

    def reset(self, key, task):
        qpos, qvel = self.start(key)
        return hc.CheetahState(self.backend.init_state(qpos, qvel), jnp.zeros((), bool)), hc.observation(qpos, qvel)


def test_rollout_tasks_jitted_and_vmapped_equals_plain_mjdata():
    env = GridResetCheetah("mujoco-batch")
    num_tasks, num_rollouts, horizon = 2, 3, 80
    policy = GaussianPolicy(14, 6, hidden=(16,), activation="tanh", preprocess=env.normalize_observation)
    params = policy.init(jax.random.key(0), 0.0)
    tasks = hc.CheetahTask(jnp.array([1.0, 0.0]))
    key = jax.random.key(11)

    def make_policy(p):
        return functools.partial(policy.act_with_noise, p)

    sample = jax.jit(
        lambda p, t, k: rollout_tasks(env, make_policy, p, t, k, num_rollouts, horizon, per_task_params=False)
    )
    batch = jax.device_get(sample(params, tasks, key))
    # the rollout's reset keys, derived as rollout_tasks / rollout_task derive them
    model = hc.load_model()
    data = mujoco.MjData(model)
    for m, task_key in enumerate(jax.random.split(key, num_tasks)):
        reset_key, _ = jax.random.split(task_key)
        for k, episode_key in enumerate(jax.random.split(reset_key, num_rollouts)):
            qpos, qvel = (np.asarray(v, np.float64) for v in env.start(episode_key))
            np.testing.assert_array_equal(
                hc.observation(qpos, qvel).astype(np.float32), batch.transitions.observations[m, k, 0]
            )
            mujoco.mj_resetData(model, data)
            data.qpos[:], data.qvel[:] = qpos, qvel
            for t in range(horizon):
                if not batch.valid[m, k, t]:
                    break
                a = np.clip(batch.transitions.actions[m, k, t], -1, 1).astype(np.float64)
                x0 = data.qpos[0]
                data.ctrl[:] = hc.swap_thighs(a, bool(tasks.swap[m]))
                mujoco.mj_step(model, data, nstep=5)
                want = hc.observation(data.qpos, data.qvel).astype(np.float32)
                np.testing.assert_array_equal(
                    batch.transitions.next_observations[m, k, t], want, err_msg=f"{m},{k},{t}"
                )
                vx = (data.qpos[0] - x0) / 0.05
                np.testing.assert_allclose(batch.rewards[m, k, t], reference_reward(vx, a), rtol=1e-5, atol=1e-5)
                assert batch.terminated[m, k, t] == (np.cos(data.qpos[2]) < 0.8)
                assert batch.info["pitch"][m, k, t] == np.float32(data.qpos[2])
    assert batch.info["forward_velocity"].shape == (num_tasks, num_rollouts, horizon)
    assert batch.valid.sum() > 200  # enough steps were compared
    assert batch.terminated.any() and not batch.valid.all()  # an episode ended: the rest was masked


def test_simulator_threads_do_not_change_a_rollout():
    """mujoco.batch steps each env on one thread: 1 or 2 threads give the same bits (a run may
    resume with another --sim-threads, as results/fig6b's DR did)."""
    policy = GaussianPolicy(14, 6, hidden=(16,), activation="tanh")
    params = policy.init(jax.random.key(0), 0.0)
    tasks = hc.CheetahTask(jnp.array([1.0, 0.0, 0.0, 1.0]))
    batches = []
    for threads in (1, 2):
        env = hc.HalfCheetahMotorEnv("mujoco-batch", threads)
        sample = jax.jit(
            lambda p, t, k, env=env: rollout_tasks(
                env, lambda q: functools.partial(policy.act_with_noise, q), p, t, k, 3, 60, per_task_params=False
            )
        )
        batches.append(jax.device_get(sample(params, tasks, jax.random.key(5))))
    one, two = batches
    np.testing.assert_array_equal(one.transitions.next_observations, two.transitions.next_observations)
    np.testing.assert_array_equal(one.rewards, two.rewards)
    np.testing.assert_array_equal(one.valid, two.valid)
    assert one.valid.sum() > 300  # 12 episodes of up to 60 steps were compared


def test_finished_episodes_are_absorbing_and_not_simulated(batch_env):
    task = hc.CheetahTask(jnp.float32(0.0))
    state, _ = batch_env.reset(jax.random.key(0), task)
    done = state._replace(done=jnp.ones((), bool))
    result = jax.jit(batch_env.step)(done, jnp.ones(6), task)
    np.testing.assert_array_equal(np.asarray(result.state.sim), np.asarray(state.sim))
    assert bool(result.state.done)


# XLA's CPU backend at -O0: the MJX step compiles in half the time (minutes on 2 busy cores)
UNOPTIMIZED = {"xla_backend_optimization_level": 0}


@pytest.mark.slow
def test_mjx_backend_agrees_with_mujoco_batch_over_a_short_horizon(batch_env):
    pytest.importorskip("mujoco.mjx")
    mjx_env = hc.HalfCheetahMotorEnv("mjx")
    n, steps = 4, 10
    keys = jax.random.split(jax.random.key(0), n)
    tasks = hc.CheetahTask((jnp.arange(n) % 2).astype(jnp.float32))
    actions = jax.random.uniform(jax.random.key(1), (steps, n, 6), minval=-1.2, maxval=1.2)

    def run(env):
        def f(keys, tasks, actions):
            state, _ = jax.vmap(env.reset)(keys, tasks)

            def body(state, action):
                r = jax.vmap(env.step)(state, action, tasks)
                return r.state, (r.observation, r.reward, r.info["pitch"])

            return jax.lax.scan(body, state, actions)[1]

        return jax.device_get(jax.jit(f, compiler_options=UNOPTIMIZED)(keys, tasks, actions))

    (obs_b, rew_b, pitch_b), (obs_m, rew_m, pitch_m) = run(batch_env), run(mjx_env)
    np.testing.assert_allclose(obs_m, obs_b, atol=1e-3)
    np.testing.assert_allclose(rew_m, rew_b, atol=1e-3)
    np.testing.assert_allclose(pitch_m, pitch_b, atol=1e-3)


def test_tasks_are_balanced_shuffled_and_heldout_covers_both(batch_env):
    swaps = [np.asarray(batch_env.sample_tasks(jax.random.key(s), 4).swap) for s in range(8)]
    assert all(sorted(s.tolist()) == [0.0, 0.0, 1.0, 1.0] for s in swaps)
    assert len({tuple(s) for s in swaps}) > 1  # the key shuffles the order
    odd = np.asarray(batch_env.sample_tasks(jax.random.key(0), 5).swap)
    assert odd.sum() in (2.0, 3.0)
    assert sorted(np.asarray(batch_env.heldout_tasks(4).swap).tolist()) == [0.0, 0.0, 1.0, 1.0]


def test_env_is_cheap_hashable_and_chosen_by_config():
    from norml.presets import resolve_config

    config = resolve_config("halfcheetah-motor", "norml")
    kwargs = config.env_options
    env = envs.make("halfcheetah-motor", **kwargs)
    assert env.backend_name == "mujoco-batch"  # auto on the CPU
    assert env == envs.make("halfcheetah-motor", **kwargs) and hash(env) == hash(
        envs.make("halfcheetah-motor", **kwargs)
    )
    assert env != envs.make("halfcheetah-motor", **{**kwargs, "sim_threads": 1})
    assert envs.make("halfcheetah-motor", **{**kwargs, "sim_backend": "mjx"}).backend_name == "mjx"
    assert (env.observation_size, env.action_size, env.horizon, env.discount) == (14, 6, 1000, 0.99)


def test_importing_norml_and_building_the_env_do_not_import_mujoco():
    code = (
        "import sys, norml, gymnasium; from norml import envs; envs.make('halfcheetah-motor');"
        "assert 'norml/HalfCheetahMotor-v0' in gymnasium.registry;"
        "assert 'mujoco' not in sys.modules, 'mujoco imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})


def test_float64_bits_encoding_is_exact():
    x = jnp.concatenate(
        [jnp.array([0.0, -0.0, 1.0, -2.5, 3e38, 1.2e-38]), jax.random.normal(jax.random.key(0), (1000,))]
    )
    bits = jax.jit(mujoco_backends.f32_to_f64_bits)(x[None])[0]
    np.testing.assert_array_equal(mujoco_backends.f64_bits_to_numpy(np.asarray(bits)), np.asarray(x).astype(np.float64))
    assert np.signbit(mujoco_backends.f64_bits_to_numpy(np.asarray(bits))[1])


@pytest.mark.filterwarnings("ignore:.*Box observation space m:UserWarning")  # unbounded, as gymnasium's own
def test_gymnasium_env_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    for swap in (False, True):
        env = gymnasium.make("norml/HalfCheetahMotor-v0", swap=swap)
        check_env(env.unwrapped, skip_render_check=True)


def test_gymnasium_env_reset_options_set_the_exact_state_and_match_the_jax_env(batch_env):
    env = gymnasium.make("norml/HalfCheetahMotor-v0", swap=True).unwrapped
    task = hc.CheetahTask(jnp.float32(1.0))
    state, _ = batch_env.reset(jax.random.key(3), task)
    qpos, qvel = decoded(state)
    obs, info = env.reset(seed=1, options={"qpos": qpos, "qvel": qvel})
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(obs, np.concatenate([qpos[2:], qvel[2:]]))
    assert info["pitch"] == qpos[2]
    step = jax.jit(batch_env.step)
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-1, 1, 6).astype(np.float32)
        result = step(state, jnp.asarray(action), task)
        state = result.state._replace(done=jnp.zeros((), bool))
        obs, reward, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(obs.astype(np.float32), np.asarray(result.observation))
        np.testing.assert_allclose(reward, float(result.reward), rtol=1e-5, atol=1e-5)
        assert terminated == bool(result.terminated) and not truncated
        assert set(info) >= {"pitch", "forward_velocity"}
    with pytest.raises(ValueError):
        env.reset(options={"qpos": np.zeros(3)})


def test_gymnasium_env_terminates_on_pitch_and_truncates_at_1000():
    env = gymnasium.make("norml/HalfCheetahMotor-v0").unwrapped
    flipped = np.zeros(9)
    flipped[2] = 1.0  # cos(1.0) = 0.54 < 0.8
    env.reset(options={"qpos": flipped, "qvel": np.zeros(9)})
    assert env.step(np.zeros(6))[2] is True
    env.reset(seed=0, options={"qpos": np.zeros(9), "qvel": np.zeros(9)})
    for t in range(1000):
        _, _, terminated, truncated, _ = env.step(np.zeros(6))
        assert not terminated
        assert truncated == (t == 999)


def test_raw_batch_throughput_runs():
    assert hc.raw_batch_throughput(num_envs=4, steps=5, threads=1) > 0


@pytest.mark.slow
def test_training_iterations_run_through_the_callback():
    from norml.presets import resolve_config
    from norml.training import train

    config = resolve_config(
        "halfcheetah-motor",
        "norml",
        overrides=dict(iterations=2, iterations_per_call=2, num_tasks=2, rollouts_per_task=4, horizon=50),
    )
    result = train(config)
    assert len(result.metrics) == 2
    assert all(np.isfinite(m["post_return"]) and m["env_steps"] > 0 for m in result.metrics)
