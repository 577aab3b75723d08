"""A TrainConfig split by what it does to the compiled programs.

- `LearnerSpec`: the fields that change a compiled program (the env, the algorithm's switches,
  sizes, horizon, epochs, constants such as the discount). Frozen and hashable: with the env,
  the algorithm and the networks built from it, it is the key the programs are kept under.
- `Hyperparams`: beta (Adam's rate), alpha (fixed, or the learned alpha's initial value), the
  initial log-std and the iterations (the linear learning-rate schedule's length). A sweep's
  trials, a vmap over seeds or another budget vary them, so they enter every program as traced
  data (a TrainState's `hyperparams`), never as constants.
- `RUN_FIELDS`: what only the host reads (the seed, output, evaluation and checkpoint cadence).

Every TrainConfig field is in exactly one of the three (tests/learner/test_spec.py).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import jax
import jax.numpy as jnp

from norml.config import EnvKwargs, TrainConfig


@dataclass(frozen=True)
class LearnerSpec:
    """The TrainConfig fields that shape a compiled program; see TrainConfig for each meaning.

    Two configs that differ only in hyperparameters, the seed or host-only fields have equal
    (and equally hashing) specs, so they share every compiled program.
    """

    env: str
    env_kwargs: EnvKwargs
    algo: str
    single_task: int
    num_tasks: int
    rollouts_per_task: int
    horizon: int
    discount: float
    policy_hidden: tuple[int, ...]
    policy_activation: str
    policy_mean_squash: str
    shared_log_std: bool
    init_std: float
    advantage_hidden: tuple[int, ...]
    advantage_activation: str
    advantage_inputs: str
    inner_lr_type: str
    inner_surrogate: str
    normalize_inner_advantages: bool
    first_order: bool
    presampling_weight: float  # 0 leaves the term out of the program
    lr_schedule: str
    ppo_clip: float
    ppo_epochs: int
    ppo_minibatches: int
    normalize_outer_advantages: bool
    max_grad_norm: float
    adam_b1: float
    adam_b2: float
    adam_eps: float
    baseline_ridge: float
    whiten_baseline_targets: bool
    eval_tasks: int  # the held-out tasks the evaluation program scores (and an oracle's task list)
    iterations_per_call: int  # the length of the compiled chunk of iterations

    @classmethod
    def from_config(cls, config: TrainConfig) -> LearnerSpec:
        """The spec of `config`: its fields named in LearnerSpec, copied."""
        return cls(**{f.name: getattr(config, f.name) for f in fields(cls)})

    @property
    def env_options(self) -> dict:
        """env_kwargs as a dict, for `norml.envs.make(spec.env, **spec.env_options)`."""
        return self.env_kwargs.as_dict()


class Hyperparams(NamedTuple):
    """The hyperparameters every program takes as data: scalars (with `--seeds`, each with a
    leading seed axis, as every TrainState leaf)."""

    outer_lr: jax.Array  # beta: Adam's learning rate (the default float)
    inner_lr_init: jax.Array  # alpha: fixed, or the learned alpha's initial value (the default float)
    log_std_init: jax.Array  # the policy's initial log-std (the default float)
    iterations: jax.Array  # int32: the iterations of the training, the linear schedule's length

    @classmethod
    def from_config(cls, config: TrainConfig) -> Hyperparams:
        """The config's values as strongly typed scalars, so that no path (a sharded state loses
        weak types) computes with them at another precision, e.g. Adam's linear schedule in
        float32 beside float64 parameters: the rates in the default float, the iterations int32
        (the dtype of Adam's step count)."""
        dtype = jnp.result_type(float)
        return cls(
            outer_lr=jnp.asarray(config.outer_lr, dtype),
            inner_lr_init=jnp.asarray(config.inner_lr_init, dtype),
            log_std_init=jnp.asarray(config.log_std_init, dtype),
            iterations=jnp.asarray(config.iterations, jnp.int32),
        )


RUN_FIELDS = (
    "seed",
    "eval_every",
    "checkpoint_every",
    "keep_checkpoints",
    "tensorboard",
    "wandb_project",
    "profile_every",
)
"""The TrainConfig fields only the host reads: the seed (it makes the run's key, which programs
take as data), the evaluation, checkpoint and profiling cadence, and the loggers."""
