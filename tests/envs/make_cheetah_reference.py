"""Record a short mujoco-batch rollout of `halfcheetah-motor`, to pin its numerics across refactors.

    python tests/envs/make_cheetah_reference.py tests/envs/data/cheetah_reference.npz

tests/envs/data/cheetah_reference.npz was written by this script at commit e0d5cb4 (before the
cheetah became the generic MuJoCo robot under an ActuatorPermutation). `rollout()` is also what
tests/envs/test_mujoco_robot.py compares against it.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

NUM_TASKS, STEPS = 4, 40


def rollout() -> dict[str, np.ndarray]:
    """Observations (T, M, 14), rewards/terminated/pitch/forward_velocity (T, M) of M tasks."""
    from norml.envs import halfcheetah as hc

    env = hc.HalfCheetahMotorEnv("mujoco-batch")
    tasks = hc.CheetahTask(jnp.array([0.0, 1.0, 1.0, 0.0]))
    keys = jax.random.split(jax.random.key(2024), NUM_TASKS)
    actions = 0.6 * jax.random.normal(jax.random.key(5), (STEPS, NUM_TASKS, 6))

    def run(keys, tasks, actions):
        state, obs0 = jax.vmap(env.reset)(keys, tasks)

        def body(state, action):
            r = jax.vmap(env.step)(state, action, tasks)
            out = (r.observation, r.reward, r.terminated, r.info["pitch"], r.info["forward_velocity"])
            return r.state, out

        return obs0, jax.lax.scan(body, state, actions)[1]

    obs0, (obs, reward, terminated, pitch, velocity) = jax.device_get(jax.jit(run)(keys, tasks, actions))
    return dict(
        initial_observation=obs0,
        observation=obs,
        reward=reward,
        terminated=terminated,
        pitch=pitch,
        forward_velocity=velocity,
    )


if __name__ == "__main__":
    np.savez(sys.argv[1], **rollout())
