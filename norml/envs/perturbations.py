"""Dynamics perturbations as composable task transforms over any functional env.

A task family = a robot (an `Env` whose own task is unused) + a `Perturbation`, whose params
pytree is the task. `perturb(robot, perturbation)` returns the family as an ordinary `Env`:

    family = perturb(PointMassEnv(sparse=False, action_bound=None), ActionRotation())

The paper's task families are all instances of these: the point's rotated actions
(ActionRotation), the cheetah's swapped hips (ActuatorPermutation) and the cartpole's biased
angle sensor (ObservationBias). Each perturbation acts where a real one would:

* on actions: on the command the policy sends, after clipping to the policy's box [-1, 1]^d,
  before the robot (whose own actuator limits, if any, then apply);
* on observations: on what the sensors report, after the robot's physics (reward and
  termination see the true state).

`Compose((p1, p2, ...))` applies several, actions and observations in order; its task is the
tuple of their params, each drawn from its own `fold_in(key, i)`.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from norml.envs.base import DelegatingEnv, Env, clip_action

Array = jax.Array
_TOLERANCE = 1e-6  # a task given in float32 at a range's edge counts as inside


class Perturbation(abc.ABC):
    """One family of dynamics changes. Subclasses are frozen dataclasses (hashable, comparable)."""

    @abc.abstractmethod
    def sample(self, key: Array, num_tasks: int) -> Any:
        """Params of `num_tasks` tasks: a pytree with a leading task axis."""

    def heldout(self, key: Array, num_tasks: int) -> Any:
        """The fixed evaluation tasks, from the family's own fixed key (default: `sample`)."""
        return self.sample(key, num_tasks)

    def outside(self, params: Any) -> str | None:
        """Why one task's params (no leading task axis; concrete values, not traced) lie outside
        what `sample` draws, naming the training range; None inside, or where the family cannot
        tell (the default: a user's perturbation says nothing unless it overrides this)."""
        return None

    def action(self, action: Array, params: Any) -> Array:
        """The command the robot receives for the (clipped) policy action [action_size]."""
        return action

    def observation(self, observation: Array, params: Any) -> Array:
        """What the sensors report for the true observation [observation_size]."""
        return observation

    @property
    def changes_actions(self) -> bool:
        """True when the perturbation overrides `action` (changes the robot's commands)."""
        return type(self).action is not Perturbation.action


# ---------------------------------------------------------------------------- action maps
class RotationParams(NamedTuple):
    """An ActionRotation task: `rotation` `[]` (one task) or `[M]` (a batch), in radians."""

    rotation: Array  # radians


@dataclass(frozen=True)
class ActionRotation(Perturbation):
    """Rotate the action's dims (i, j) by an unknown angle drawn from U(low, high)."""

    dims: tuple[int, int] = (0, 1)
    low: float = 0.0
    high: float = 2 * math.pi

    def sample(self, key, num_tasks):
        """`num_tasks` angles from U(low, high): `RotationParams` with `rotation` `[num_tasks]`."""
        return RotationParams(jax.random.uniform(key, (num_tasks,), minval=self.low, maxval=self.high))

    def outside(self, params):
        width = self.high - self.low
        if width >= 2 * math.pi - _TOLERANCE:  # every angle, up to a turn
            return None
        rotation = float(np.asarray(params.rotation))
        if (rotation - self.low) % (2 * math.pi) <= width + _TOLERANCE:
            return None
        return f"rotation {rotation:g} rad is outside the training range [{self.low:.4g}, {self.high:.4g}] (mod 2 pi)"

    def action(self, action, params):
        """`action` `[act]` with its dims (i, j) rotated by `params.rotation` (one task's scalar)."""
        i, j = self.dims
        c, s = jnp.cos(params.rotation), jnp.sin(params.rotation)
        if action.shape[-1] == 2 and (i, j) == (0, 1):
            return jnp.stack([c * action[0] - s * action[1], s * action[0] + c * action[1]])
        ai, aj = action[..., i], action[..., j]
        return action.at[..., i].set(c * ai - s * aj).at[..., j].set(s * ai + c * aj)


class LinearMapParams(NamedTuple):
    """An ActionLinearMap task: `matrix` `[act, act]` (one task) or `[M, act, act]`."""

    matrix: Array  # [action_size, action_size]: command = matrix @ action


@dataclass(frozen=True)
class ActionLinearMap(Perturbation):
    """command = M a, M = I + scale * N(0, 1) per entry: an unknown mixing of the actuators."""

    action_size: int
    scale: float = 0.3

    def sample(self, key, num_tasks):
        """`num_tasks` matrices I + scale N(0, 1): `LinearMapParams` with `matrix` `[num_tasks, act, act]`."""
        noise = jax.random.normal(key, (num_tasks, self.action_size, self.action_size))
        return LinearMapParams(jnp.eye(self.action_size) + self.scale * noise)

    def action(self, action, params):
        """`params.matrix @ action`: `[act]` -> `[act]`."""
        return params.matrix @ action


class PermutationParams(NamedTuple):
    """An ActuatorPermutation task: `swap` `[]` (one task) or `[M]`, 1.0 = swapped."""

    swap: Array  # 1.0 where the task exchanges the pairs' actuators, 0.0 where not


@dataclass(frozen=True)
class ActuatorPermutation(Perturbation):
    """Exchange the actuators of each pair in `pairs` (wired the wrong way round) in some tasks.

    Training tasks are half swapped, half normal, in an order shuffled by the key (an odd one
    out is swapped with probability 1/2); held-out tasks alternate normal, swapped, ...
    """

    pairs: tuple[tuple[int, int], ...] = ((0, 3),)

    def sample(self, key, num_tasks):
        """`num_tasks` training tasks, half of them swapped: `PermutationParams` with `swap` `[num_tasks]`."""
        order_key, odd_key = jax.random.split(key)
        half = num_tasks // 2
        swap = jnp.concatenate([jnp.ones(half), jnp.zeros(half)])
        if num_tasks % 2:
            swap = jnp.concatenate([swap, jax.random.bernoulli(odd_key, 0.5, (1,)).astype(jnp.float32)])
        return PermutationParams(jax.random.permutation(order_key, swap))

    def heldout(self, key, num_tasks):
        """Held-out tasks alternating normal, swapped, ...: `swap` `[num_tasks]` (the key is unused)."""
        del key  # there are only two tasks
        return PermutationParams((jnp.arange(num_tasks) % 2).astype(jnp.float32))

    def outside(self, params):
        swap = float(np.asarray(params.swap))
        return None if swap in (0.0, 1.0) else f"swap {swap:g} is not a training task (0: as built, 1: swapped)"

    def permutation(self, size: int) -> np.ndarray:
        """The index order `[size]` that exchanges every pair of `pairs`."""
        order = np.arange(size)
        for i, j in self.pairs:
            order[i], order[j] = order[j], order[i]
        return order

    def action(self, action, params):
        """`action` `[..., act]` with the pairs exchanged where `params.swap` is 1 (jax or numpy arrays)."""
        xp = jnp if isinstance(action, jax.Array) else np
        swapped = action[..., self.permutation(action.shape[-1])]
        return xp.where(xp.asarray(params.swap, bool)[..., None], swapped, action)


class GainParams(NamedTuple):
    """An ActuatorGain task: `gain` `[act]` (one task) or `[M, act]`."""

    gain: Array  # [action_size]: command_k = gain_k * a_k


@dataclass(frozen=True)
class ActuatorGain(Perturbation):
    """Each actuator's gain from U(low, high), its sign flipped with probability `flip`."""

    action_size: int
    low: float = 0.5
    high: float = 1.5
    flip: float = 0.0

    def sample(self, key, num_tasks):
        """`num_tasks` gain vectors: `GainParams` with `gain` `[num_tasks, act]`, negative where flipped."""
        gain_key, sign_key = jax.random.split(key)
        gain = jax.random.uniform(gain_key, (num_tasks, self.action_size), minval=self.low, maxval=self.high)
        flipped = jax.random.bernoulli(sign_key, self.flip, (num_tasks, self.action_size))
        return GainParams(jnp.where(flipped, -gain, gain))

    def outside(self, params):
        gain = np.asarray(params.gain, np.float64).reshape(-1)
        size = np.abs(gain)
        wrong_sign = (gain < 0) if self.flip == 0 else (gain > 0) if self.flip == 1 else np.zeros(gain.shape, bool)
        bad = (size < self.low - _TOLERANCE) | (size > self.high + _TOLERANCE) | wrong_sign
        if not bad.any():
            return None
        signs = {0.0: "positive", 1.0: "negative"}.get(self.flip, "either sign")
        return (
            f"gains {np.round(gain, 4).tolist()} are outside the training range: each "
            f"|gain| in [{self.low:g}, {self.high:g}], {signs}"
        )

    def action(self, action, params):
        """`params.gain * action`: `[act]` -> `[act]`."""
        return params.gain * action


class SignParams(NamedTuple):
    """An ActuatorSigns task: `signs` `[act]` (one task) or `[M, act]`, each +1 or -1."""

    signs: Array  # [action_size]: +1 where the actuator is wired as labeled, -1 where reversed


@dataclass(frozen=True)
class ActuatorSigns(Perturbation):
    """Some actuators reversed (a motor mounted backwards, a swapped wire): command_k = s_k a_k.

    A task is one of the sign `patterns` (each a tuple of +1/-1, one per actuator). Training
    tasks cycle through the patterns in an order shuffled by the key, so that every pattern is
    equally common (the remainder is drawn at random); held-out tasks cycle through them in
    order: `heldout(key, len(patterns))` is each pattern once. Unlike a rotation or a gain, a
    reversal asks for the opposite action on the same state, so no single policy serves the
    patterns: the robot analogue of the point task's rotations.
    """

    patterns: tuple[tuple[float, ...], ...]

    def __post_init__(self):
        sizes = {len(p) for p in self.patterns}
        if not self.patterns or len(sizes) != 1:
            raise ValueError(f"ActuatorSigns needs patterns of one length, got {self.patterns!r}")
        if any(v not in (-1, 1) for p in self.patterns for v in p):
            raise ValueError(f"ActuatorSigns patterns hold +1 or -1 only, got {self.patterns!r}")

    @classmethod
    def all_reversed(cls, action_size: int) -> ActuatorSigns:
        """Two tasks: every actuator as labeled, or every one reversed (a driver's polarity)."""
        return cls(((1.0,) * action_size, (-1.0,) * action_size))

    def _table(self) -> Array:
        return jnp.asarray(self.patterns, jnp.float32)

    def sample(self, key, num_tasks):
        """`num_tasks` training tasks, the patterns equally often: `SignParams` with `signs` `[num_tasks, act]`."""
        order_key, rest_key = jax.random.split(key)
        count = len(self.patterns)
        cycled = jnp.arange(num_tasks - num_tasks % count) % count
        rest = jax.random.choice(rest_key, count, (num_tasks % count,), replace=False)
        index = jax.random.permutation(order_key, jnp.concatenate([cycled, rest]))
        return SignParams(self._table()[index])

    def heldout(self, key, num_tasks):
        """The patterns in order, cycling: `SignParams` with `signs` `[num_tasks, act]` (the key is unused)."""
        del key  # the patterns in order, so that each held-out task is known
        return SignParams(self._table()[jnp.arange(num_tasks) % len(self.patterns)])

    def outside(self, params):
        signs = tuple(float(v) for v in np.asarray(params.signs).reshape(-1))
        if signs in {tuple(float(v) for v in p) for p in self.patterns}:
            return None
        known = ", ".join(str([int(v) for v in p]) for p in self.patterns)
        return f"signs {[round(v, 4) for v in signs]} are not a training task (one of {known})"

    def action(self, action, params):
        """`params.signs * action`: `[act]` -> `[act]`."""
        return params.signs * action


# ---------------------------------------------------------------------------- sensors
class BiasParams(NamedTuple):
    """An ObservationBias task: `bias` `[]` (one task) or `[M]`, in the observation entry's units."""

    bias: Array  # added to the reading of observation entry `index`


@dataclass(frozen=True)
class ObservationBias(Perturbation):
    """A sensor (observation entry `index`) reads off by an unknown bias from U(-max_bias, max_bias)."""

    index: int
    max_bias: float

    def sample(self, key, num_tasks):
        """`num_tasks` biases from U(-max_bias, max_bias): `BiasParams` with `bias` `[num_tasks]`."""
        return BiasParams(jax.random.uniform(key, (num_tasks,), minval=-self.max_bias, maxval=self.max_bias))

    def outside(self, params):
        bias = float(np.asarray(params.bias))
        if abs(bias) <= self.max_bias + _TOLERANCE:
            return None
        return f"bias {bias:g} is outside the training range [{-self.max_bias:.4g}, {self.max_bias:.4g}]"

    def observation(self, observation, params):
        """`observation` `[..., obs]` with `params.bias` added to entry `index`."""
        return observation.at[..., self.index].add(params.bias)


# ---------------------------------------------------------------------------- composition
@dataclass(frozen=True)
class Compose(Perturbation):
    """Several perturbations at once; the task is the tuple of their params."""

    parts: tuple[Perturbation, ...]

    def sample(self, key, num_tasks):
        """The tuple of every part's `sample`, part i from `fold_in(key, i)`; each with a leading axis `num_tasks`."""
        return tuple(p.sample(jax.random.fold_in(key, i), num_tasks) for i, p in enumerate(self.parts))

    def heldout(self, key, num_tasks):
        """The tuple of every part's `heldout`, part i from `fold_in(key, i)`."""
        return tuple(p.heldout(jax.random.fold_in(key, i), num_tasks) for i, p in enumerate(self.parts))

    def outside(self, params):
        reasons = [p.outside(q) for p, q in zip(self.parts, params, strict=True)]
        return "; ".join(r for r in reasons if r is not None) or None

    def action(self, action, params):
        """Every part's `action` in order: `[act]` -> `[act]`."""
        for part, part_params in zip(self.parts, params, strict=True):
            action = part.action(action, part_params)
        return action

    def observation(self, observation, params):
        """Every part's `observation` in order: `[..., obs]` -> `[..., obs]`."""
        for part, part_params in zip(self.parts, params, strict=True):
            observation = part.observation(observation, part_params)
        return observation

    @property
    def changes_actions(self) -> bool:
        """True when any part changes actions."""
        return any(p.changes_actions for p in self.parts)


# ---------------------------------------------------------------------------- the family
@dataclass(frozen=True, eq=True)
class PerturbedEnv(DelegatingEnv):
    """`robot` under `perturbation`: the task is the perturbation's params.

    The robot's step and reset get `task=None`. Held-out tasks come from `heldout_seed`, so they
    never depend on a run's seed. `robot.info` keys pass through unchanged (the true state).
    """

    robot: Env
    perturbation: Perturbation
    name: str
    heldout_seed: int = 0

    @property
    def inner(self) -> Env:
        """The robot, unperturbed."""
        return self.robot

    def sample_tasks(self, key, num_tasks):
        """The perturbation's `sample`: a params pytree with a leading axis `num_tasks`."""
        return self.perturbation.sample(key, num_tasks)

    def heldout_tasks(self, num_tasks):
        """The perturbation's `heldout` from `jax.random.key(heldout_seed)`: leading axis `num_tasks`."""
        return self.perturbation.heldout(jax.random.key(self.heldout_seed), num_tasks)

    def task_outside_training(self, task):
        return self.perturbation.outside(task)

    def reset(self, key, task):
        """The robot's `(state, observation [obs])`, the observation as the perturbed sensors report it."""
        state, observation = self.robot.reset(key, None)
        return state, self.perturbation.observation(observation, task)

    def step(self, state, action, task):
        """The robot's step on the perturbed command for the raw `action` `[act]` (clipped to [-1, 1] first)."""
        command = self.perturbation.action(clip_action(action), task) if self.perturbation.changes_actions else action
        result = self.robot.step(state, command, None)
        return result._replace(observation=self.perturbation.observation(result.observation, task))

    def __repr__(self) -> str:
        return f"PerturbedEnv({self.name!r}: {self.robot!r} under {self.perturbation!r})"


def perturb(robot: Env, perturbation: Perturbation, name: str | None = None, heldout_seed: int = 0) -> PerturbedEnv:
    """The task family of `robot` under `perturbation` (named `<robot>-perturbed` by default)."""
    return PerturbedEnv(robot, perturbation, name or f"{robot.name}-perturbed", heldout_seed)


__all__ = [
    "ActionLinearMap",
    "ActionRotation",
    "ActuatorGain",
    "ActuatorPermutation",
    "ActuatorSigns",
    "Compose",
    "ObservationBias",
    "PerturbedEnv",
    "Perturbation",
    "perturb",
]
