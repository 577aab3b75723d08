"""What a training carries between meta-iterations: the TrainState."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax

from norml.envs.base import Env
from norml.learner.spec import Hyperparams
from norml.networks import Params


class TrainState(NamedTuple):
    """A training's whole state: the parameters, Adam's state, the RNG key, the iteration and the
    hyperparameters as data. With `--seeds`, every leaf carries a leading seed axis."""

    params: Params
    opt_state: Any
    key: jax.Array
    iteration: jax.Array  # int32 scalar: iterations completed
    hyperparams: Hyperparams  # beta, alpha, the initial log-std, the iterations: the config's; not checkpointed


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
