"""The functional environment interface.

A task is a params pytree (gymnax style): the same pure `reset`/`step` functions serve every
task, and a batch of tasks is the same pytree with a leading axis, so tasks vmap like data.
"""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array
Task = Any  # a pytree of arrays; one leading axis per batch of tasks
EnvState = Any  # a pytree of arrays


class StepResult(NamedTuple):
    """What `Env.step` returns for one transition of one episode (shapes without batch axes)."""

    state: EnvState
    observation: Array  # physical units, before any network scaling
    reward: Array  # scalar
    terminated: Array  # bool scalar: a true end of the episode (not the time limit)
    info: dict = {}  # extra per-step quantities to record (e.g. the cheetah's pitch); fixed keys


class Env(abc.ABC):
    """One family of tasks. Subclasses are stateless, hashable and cheap to build."""

    name: str
    observation_size: int
    action_size: int
    horizon: int  # default episode length H (reaching it is truncation)
    discount: float  # default discount for returns

    @abc.abstractmethod
    def sample_tasks(self, key: Array, num_tasks: int) -> Task:
        """`num_tasks` training tasks drawn from the task distribution: a pytree whose every leaf
        has the leading axis `num_tasks` (`[M]`, `[M, d]`, ...)."""

    @abc.abstractmethod
    def heldout_tasks(self, num_tasks: int) -> Task:
        """A fixed, seeded set of evaluation tasks (independent of any training key), shaped as
        `sample_tasks`' (leading axis `num_tasks`)."""

    def task_outside_training(self, task: Task) -> str | None:
        """Why the one task `task` (no leading axis; concrete values) lies outside the training
        task distribution (`sample_tasks`), naming that distribution's range; None when it lies
        inside or the env cannot tell (this default). `norml rollout` and `norml record` warn
        with it; a perturbed family answers through its perturbation's `outside`."""
        del task
        return None

    @abc.abstractmethod
    def reset(self, key: Array, task: Task) -> tuple[EnvState, Array]:
        """Initial state and observation `[obs]` (physical units) of one episode; `task` is one
        task (the pytree without its leading axis)."""

    @abc.abstractmethod
    def step(self, state: EnvState, action: Array, task: Task) -> StepResult:
        """One transition of one episode under one task. `action` `[act]` is the policy's raw
        sample; the env clips and scales it. The result's `reward` and `terminated` are scalars."""

    @abc.abstractmethod
    def normalize_observation(self, observation: Array) -> Array:
        """Map physical observations `[..., obs]` onto the scale the networks see (about [-1, 1]),
        shape unchanged."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class DelegatingEnv(Env):
    """An env built around another (`inner`), whose sizes, horizon, discount and observation
    scale it keeps: a perturbed robot, one task of a family."""

    @property
    def inner(self) -> Env:
        """The env this one is built around."""
        raise NotImplementedError

    @property
    def observation_size(self) -> int:  # type: ignore[override]
        """The inner env's observation size."""
        return self.inner.observation_size

    @property
    def action_size(self) -> int:  # type: ignore[override]
        """The inner env's action size."""
        return self.inner.action_size

    @property
    def horizon(self) -> int:  # type: ignore[override]
        """The inner env's episode length H."""
        return self.inner.horizon

    @property
    def discount(self) -> float:  # type: ignore[override]
        """The inner env's discount."""
        return self.inner.discount

    def normalize_observation(self, observation: Array) -> Array:
        """The inner env's scaling: `[..., obs]` -> `[..., obs]`."""
        return self.inner.normalize_observation(observation)


class Robot(Env):
    """An Env with one task, its own dynamics: a perturbation (norml.envs.perturbations) adds tasks.

    Its `task` argument is unused (a PerturbedEnv passes None); the task arrays are empty.
    """

    def sample_tasks(self, key: Array, num_tasks: int) -> Task:
        """Empty tasks: `[num_tasks, 0]` zeros."""
        del key
        return jnp.zeros((num_tasks, 0))

    def heldout_tasks(self, num_tasks: int) -> Task:
        """Empty tasks: `[num_tasks, 0]` zeros."""
        return jnp.zeros((num_tasks, 0))


def clip_action(action: Array) -> Array:
    """`action` `[..., act]` clipped to the policy's action space [-1, 1]^d (the stored action stays unclipped)."""
    return jnp.clip(action, -1.0, 1.0)
