"""What a training carries between meta-iterations, and how hyperparameters enter it as data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax

from norml.envs.base import Env
from norml.networks import Params

HYPERPARAMETERS = ("outer_lr", "inner_lr_init", "log_std_init")
"""Config fields that reach the compiled programs only as data, a TrainState's `hyperparams`:
Adam's rate beta, alpha (fixed, or the learned alpha's initial value) and the initial log-std.
Configs that differ only in them compile to one program (`structure`): a sweep's trials share it."""

TRACED = float("nan")  # what `structure` puts in those fields: a value read from it by mistake poisons the run


class TrainState(NamedTuple):
    """A training's whole state: the parameters, Adam's state, the RNG key, the iteration and the
    hyperparameters as data. With `--seeds`, every leaf carries a leading seed axis."""

    params: Params
    opt_state: Any
    key: jax.Array
    iteration: jax.Array  # int32 scalar: iterations completed
    hyperparams: dict[str, jax.Array]  # HYPERPARAMETERS -> scalar, from the config; not checkpointed


@dataclass(frozen=True)
class NormalizeObservation:
    """`env.normalize_observation` as the networks' `preprocess`.

    Unlike the bound method (equal only for the same env object) it is equal, and hashes
    equal, for equal envs, so equal configs build equal networks and learners (deploy's
    compiled-act cache keys on the policy).
    """

    env: Env

    def __call__(self, observation: jax.Array) -> jax.Array:
        return self.env.normalize_observation(observation)
