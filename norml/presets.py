"""Presets: the authors' hyperparameters per (env, algorithm), from their released configs.

`resolve_config` builds the config a run uses: the field defaults, then the env's registered
defaults (its horizon, discount and batch sizes), then the (env, algo) preset where one exists
(else ALGORITHM_DEFAULTS), then a config file, then command-line overrides; then validation.
Any registered env trains without a preset.
"""

from __future__ import annotations

from typing import Any

from norml import envs
from norml.algorithms import ALGORITHM_NAMES
from norml.config import TrainConfig, apply_overrides, coerce, validate
from norml.errors import ConfigError


def _inner(lr: float, kind: str, **rest) -> dict[str, Any]:
    return dict(inner_lr_init=lr, inner_lr_type=kind, **rest)


_RATIO = dict(inner_surrogate="ratio")  # the reference's MAML inner loss form
# Ours, not the reference's: a tanh-bounded policy mean on the sparse point task. With the raw
# mean, the inner step (alpha = 9) pushes the adapted means far outside the clipped action box
# (|mu| 5-14 in collapsing seeds); every sample then acts the same, no gradient brings the mean
# back, and 6 of 10 diagnostic seeds (100-109) failed. Same policy class for every algorithm.
_BOUNDED_MEAN = dict(policy_mean_squash="tanh")
_DR = dict(inner_lr_init=0.0, inner_lr_type="fixed")
# the reference's cheetah networks: a linear policy (14-100-6, identity), a 50-1 ReLU A_psi,
# whitened baseline targets (the paper's 2x50 tanh: policy_hidden=50,50 policy_activation=tanh)
_CHEETAH = dict(
    policy_hidden=(100,),
    policy_activation="identity",
    advantage_hidden=(50,),
    advantage_activation="relu",
    whiten_baseline_targets=True,
)

# (env, algo) -> the reference's alpha, alpha type, beta and initial log-std.
PRESETS: dict[tuple[str, str], dict[str, Any]] = {
    # -A*logp, not the reference's ratio form: with it the meta-gradient blew up (norms > 1e3)
    # and post_return fell to about -20 in 2 of 3 seeds (0 and 2) over 1000 iterations; with
    # -A*logp all three end at -3.3 to -4.2. (maml-offset is better with the ratio form.)
    ("point-shaped", "maml"): dict(**_inner(0.02, "per_parameter"), outer_lr=7e-3, log_std_init=-3.0),
    ("point-shaped", "maml-offset"): dict(**_inner(0.1, "per_parameter"), **_RATIO, outer_lr=3e-3, log_std_init=-3.0),
    ("point-shaped", "maml-laf"): dict(**_inner(0.7, "fixed"), outer_lr=6e-4, log_std_init=-3.25),
    ("point-shaped", "norml"): dict(**_inner(10.0, "fixed"), outer_lr=6e-3, log_std_init=-0.75),
    # no DR config in the reference: ours, with the MAML preset's beta
    ("point-shaped", "dr"): dict(**_DR, outer_lr=7e-3, log_std_init=-1.0),
    ("point-sparse", "maml"): dict(
        **_BOUNDED_MEAN, **_inner(1e-4, "per_parameter"), **_RATIO, outer_lr=2e-3, log_std_init=-1.25
    ),
    ("point-sparse", "maml-offset"): dict(
        **_BOUNDED_MEAN, **_inner(7.0, "per_parameter"), **_RATIO, outer_lr=2e-3, log_std_init=-0.5
    ),
    ("point-sparse", "maml-laf"): dict(**_BOUNDED_MEAN, **_inner(2e-5, "fixed"), outer_lr=1e-3, log_std_init=-1.0),
    ("point-sparse", "norml"): dict(**_BOUNDED_MEAN, **_inner(9.0, "fixed"), outer_lr=2.6e-3, log_std_init=-0.6),
    ("point-sparse", "dr"): dict(**_BOUNDED_MEAN, **_DR, outer_lr=2e-3, log_std_init=-1.0),
    # the shipped DR checkpoint's values (beta 3.1e-3, log-std -1.02), not the table's (2e-4, -4.0):
    # over 1000 iterations (seed 0) the table's values stay at post_return ~44, these reach ~498
    ("cartpole-sensor", "dr"): dict(**_DR, outer_lr=3.1e-3, log_std_init=-1.02),
    ("cartpole-sensor", "maml"): dict(**_inner(1e-2, "per_parameter"), **_RATIO, outer_lr=1e-2, log_std_init=-0.5),
    ("cartpole-sensor", "maml-offset"): dict(
        **_inner(0.1, "per_parameter"), **_RATIO, outer_lr=4e-4, log_std_init=-3.5
    ),
    ("cartpole-sensor", "maml-laf"): dict(**_inner(1e-5, "per_parameter"), outer_lr=3e-3, log_std_init=-0.5),
    ("cartpole-sensor", "norml"): dict(**_inner(7e-4, "per_parameter"), outer_lr=3e-4, log_std_init=-3.5),
    ("halfcheetah-motor", "dr"): dict(**_DR, **_CHEETAH, outer_lr=1.2e-3, log_std_init=-1.61),
    ("halfcheetah-motor", "maml"): dict(
        **_inner(4.5e-4, "per_parameter"), **_RATIO, **_CHEETAH, outer_lr=8.7e-5, log_std_init=-1.17
    ),
    ("halfcheetah-motor", "maml-offset"): dict(
        **_inner(5e-5, "per_parameter"), **_RATIO, **_CHEETAH, outer_lr=1.5e-4, log_std_init=-0.8
    ),
    ("halfcheetah-motor", "maml-laf"): dict(**_inner(3e-5, "fixed"), **_CHEETAH, outer_lr=5e-4, log_std_init=-1.5),
    ("halfcheetah-motor", "norml"): dict(**_inner(3e-5, "fixed"), **_CHEETAH, outer_lr=5e-4, log_std_init=-1.9),
}


# Without a preset: the field defaults, except where an algorithm needs otherwise (DR takes no
# inner step). These are starting points to sweep from (`norml sweep`), not tuned values.
ALGORITHM_DEFAULTS: dict[str, dict[str, Any]] = {"dr": _DR}

# Gymnasium's v5 robots under swapped actuators or a biased sensor (norml.envs.locomotion). Ours,
# not the paper's: episodes of 200 steps instead of Gymnasium's 1000 (a fifth of the simulation
# per iteration, which 2 CPU cores need for a run within minutes), else each algorithm's defaults
# (alpha 0.1 fixed, beta 1e-3, log-std 0, 2x50 tanh policy, 2x50 ReLU A_psi). Checked on seed 100
# only (hopper-swap and hopper-sensor, 150 iterations) before the reported runs, `norml experiment
# FAMILY` (seeds 0-2, 100 iterations; docs/environments.md, "The MuJoCo families"). The ant alone starts at
# log-std -1: with std 1 its 8 actuators' control cost (0.5 |a|^2 a step) outweighs the healthy
# reward, and NoRML's returns stayed negative (seed 0: pre -54, post -46 at iteration 100); at
# log-std -1 they are positive from the start (seed 100: pre 86, post 102 at iteration 40).
LOCOMOTION_FAMILIES = (
    "ant-swap",
    "hopper-swap",
    "walker-swap",
    "hopper-sensor",
    "walker-sensor",
    "ant-reverse",
    "hopper-reverse",
    "walker-reverse",
    "halfcheetah-reverse",
)
_LOCOMOTION = dict(horizon=200)
_FAMILY_FIELDS = {"ant-swap": dict(log_std_init=-1.0), "ant-reverse": dict(log_std_init=-1.0)}
PRESETS.update(
    {
        (family, algo): {**ALGORITHM_DEFAULTS.get(algo, {}), **_LOCOMOTION, **_FAMILY_FIELDS.get(family, {})}
        for family in LOCOMOTION_FAMILIES
        for algo in ALGORITHM_NAMES
    }
)

# `--network` overlays on any preset: the paper's networks (section 5: 2 x 50 tanh policy with
# one log-std per action dim, 2 x 50 ReLU A_psi) or the reference code's.
_REFERENCE_POINT_NETWORKS = dict(
    policy_hidden=(50, 50),
    policy_activation="tanh",
    advantage_hidden=(50, 50),
    advantage_activation="tanh",
    shared_log_std=True,
)
_PAPER_NETWORKS = dict(
    policy_hidden=(50, 50),
    policy_activation="tanh",
    advantage_hidden=(50, 50),
    advantage_activation="relu",
    shared_log_std=False,
)
# network name -> env -> overlay; the paper's networks fit any env ("*")
NETWORKS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"*": _PAPER_NETWORKS},
    "reference": {
        "point-shaped": _REFERENCE_POINT_NETWORKS,
        "point-sparse": _REFERENCE_POINT_NETWORKS,
        "cartpole-sensor": _REFERENCE_POINT_NETWORKS,
        "halfcheetah-motor": dict(
            policy_hidden=(100,),
            policy_activation="identity",
            advantage_hidden=(50,),
            advantage_activation="relu",
            shared_log_std=True,
        ),
    },
}


def preset_names() -> list[str]:
    """Every preset as "ENV/ALGO"."""
    return [f"{env}/{algo}" for env, algo in PRESETS]


def resolve_config(
    env: str,
    algo: str,
    file_fields: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    network: str | None = None,
) -> TrainConfig:
    """The fully resolved, validated config for training `algo` on `env` (any registered env).

    `network` ("paper" or "reference") overlays the paper's or the reference code's network
    sizes on the preset, before the config file and the overrides.
    """
    if network is not None and network not in NETWORKS:
        raise ConfigError(f"unknown network {network!r}; choose one of: {', '.join(NETWORKS)}")
    for source in (file_fields or {}, overrides or {}):
        for key in ("env", "algo"):
            if key in source and source[key] != (env if key == "env" else algo):
                raise ConfigError(
                    f"{key} {source[key]!r} conflicts with the run's {key} {env if key == 'env' else algo!r}"
                )
    preset = PRESETS.get((env, algo), ALGORITHM_DEFAULTS.get(algo, {}))
    # unknown env or algorithm names fail first, with their own message (with the preset
    # applied: a bare dr config would break dr's own alpha = 0 rule)
    env_kwargs = {}
    for source in (file_fields or {}, overrides or {}):
        if "env_kwargs" in source:
            env_kwargs = coerce("env_kwargs", source["env_kwargs"]).as_dict()
    validate(TrainConfig(env=env, algo=algo, env_kwargs=coerce("env_kwargs", env_kwargs)).replace(**preset))
    config = TrainConfig(env=env, algo=algo)
    overlay: dict[str, Any] = {}
    if network is not None:
        overlays = NETWORKS[network]
        if env not in overlays and "*" not in overlays:
            raise ConfigError(f"no {network!r} networks for env {env!r}; they exist for: {', '.join(overlays)}")
        overlay = overlays.get(env, overlays.get("*", {}))
    try:
        defaults = envs.env_defaults(env, **env_kwargs)
    except envs.UnknownEnvError as exc:
        raise ConfigError(str(exc)) from None
    for source in (defaults, preset, overlay, file_fields or {}, overrides or {}):
        config = apply_overrides(config, source)
    return validate(config)
