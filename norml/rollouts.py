"""Sampling K episodes per task for a batch of tasks in one traced computation.

Layout of every array: [task, rollout, time, ...]. Each rollout is one episode of at most H
steps; once it terminates, the env state is frozen and the remaining steps are masked out
(`valid` is False), so K rollouts are exactly K episodes and nothing partial is dropped.

The unroll sees the policy only as a callable (as brax's `acting.generate_unroll` does):

    act(observation, noise) -> (action, log_prob)

`observation` is physical, [..., obs] (the networks preprocess it themselves); `noise` is
standard normal, [..., env.action_size], drawn by the unroll (all zeros for deterministic
acting); `log_prob` [...] is what the batch records as log pi(a|s). `make_policy(params)`
builds one from parameters (brax's `make_policy`), e.g. `functools.partial(policy.act_with_noise,
params)` for a `GaussianPolicy`; `rollout_tasks` calls it inside the vmap over tasks, so the
parameters may differ per task.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from norml.envs.base import Env, Task
from norml.networks import Params

Policy = Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]  # act(observation, noise)
MakePolicy = Callable[[Params], Policy]  # make_policy(params) -> act


class Transitions(NamedTuple):
    """What a reward-free adaptation step may see: (s, a, s') and the validity mask."""

    observations: jax.Array  # [..., H, obs] physical units
    actions: jax.Array  # [..., H, act] the unclipped samples that were scored
    next_observations: jax.Array  # [..., H, obs]
    valid: jax.Array  # [..., H] bool: the step happened (the episode had not ended before it)


class Batch(NamedTuple):
    """Sampled episodes: the transitions and what training also sees; every array `[..., H, ...]`
    (`[K, H, ...]` from `rollout_task`, `[M, K, H, ...]` from `rollout_tasks`)."""

    transitions: Transitions
    rewards: jax.Array  # [..., H], zero where not valid
    terminated: jax.Array  # [..., H] bool: true episode end at this step (not truncation)
    log_probs: jax.Array  # [..., H] log pi(a|s) of the sampling policy, at sampling time
    info: dict = {}  # [..., H, ...] per-step extras reported by the env (StepResult.info)

    @property
    def valid(self) -> jax.Array:
        """The validity mask `[..., H]` of the transitions."""
        return self.transitions.valid


def episode_returns(batch: Batch) -> jax.Array:
    """Undiscounted return of every episode: [..., K]."""
    return jnp.sum(batch.rewards, axis=-1)


def rollout_task(
    env: Env,
    act: Policy,
    task: Task,
    key: jax.Array,
    num_rollouts: int,
    horizon: int,
    *,
    deterministic: bool = False,
) -> Batch:
    """K episodes of one task under the policy `act(observation, noise)`: arrays shaped [K, H, ...].

    `deterministic` feeds the policy zero noise (its mean action, for evaluation); log-probs are
    then those of the mean action.
    """
    reset_key, step_key = jax.random.split(key)
    states, observations = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(reset_key, num_rollouts), task)
    alive = jnp.ones((num_rollouts,), bool)

    def one_step(carry, noise):
        states, observations, alive = carry
        actions, log_probs = act(observations, noise)  # batched over the K rollouts
        result = jax.vmap(env.step, in_axes=(0, 0, None))(states, actions, task)

        def keep(new, old):
            return jnp.where(alive.reshape(alive.shape + (1,) * (new.ndim - 1)), new, old)

        next_states = jax.tree_util.tree_map(keep, result.state, states)
        next_observations = keep(result.observation, observations)
        rewards = jnp.where(alive, result.reward, 0.0)
        terminated = alive & result.terminated
        out = (observations, actions, next_observations, alive, rewards, terminated, log_probs, result.info)
        return (next_states, next_observations, alive & ~terminated), out

    # all action noise in one draw: far cheaper on CPU than H small draws inside the scan
    noise = jax.random.normal(step_key, (horizon, num_rollouts, env.action_size), observations.dtype)
    if deterministic:
        noise = jnp.zeros_like(noise)
    _, out = jax.lax.scan(one_step, (states, observations, alive), noise)
    # scan stacks time first: [H, K, ...] -> [K, H, ...]
    obs, actions, next_obs, valid, rewards, terminated, log_probs, info = jax.tree_util.tree_map(
        lambda a: jnp.swapaxes(a, 0, 1), out
    )
    return Batch(Transitions(obs, actions, next_obs, valid), rewards, terminated, log_probs, info)


def rollout_tasks(
    env: Env,
    make_policy: MakePolicy,
    params: Params,
    tasks: Task,
    key: jax.Array,
    num_rollouts: int,
    horizon: int,
    *,
    per_task_params: bool,
    deterministic: bool = False,
) -> Batch:
    """K episodes for every task under the policy `make_policy(params)`: arrays shaped [M, K, H, ...].

    `per_task_params=True`: the leaves of `params` carry a leading task axis and task i is
    explored by its own policy (the adapted theta_i); False: one policy (the meta-policy theta)
    explores every task. `key`: one key, split over the tasks, or [M] keys, one per task.
    """
    num_tasks = jax.tree_util.tree_leaves(tasks)[0].shape[0]
    keys = key if key.ndim == 1 else jax.random.split(key, num_tasks)

    def fn(p, t, k):
        return rollout_task(env, make_policy(p), t, k, num_rollouts, horizon, deterministic=deterministic)

    return jax.vmap(fn, in_axes=(0 if per_task_params else None, 0, 0))(params, tasks, keys)
