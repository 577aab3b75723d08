"""The typed, frozen training config, its validation and its parsing from text.

A config is resolved in layers: field defaults < the env's defaults < the (env, algo) preset
< a config file < command-line overrides. Every value is checked against its field's type, so
a typo or a wrong value is an error that names the field, never a silent default.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from norml.algorithms import ALGORITHM_NAMES
from norml.errors import ConfigError


class EnvKwargs(tuple):
    """An env's options: sorted (name, value) pairs of JSON scalars (or tuples of them); hashable.

    From a config file it is an object ({"reference_observation": true}); on the command line
    `--env-kwargs name=value,name=value` (values read as JSON where they parse, else as text).
    """

    def as_dict(self) -> dict[str, Any]:
        """The options as a dict, name -> value: the factory's keyword arguments."""
        return dict(self)


def _doc(text: str, **kwargs) -> Any:
    return field(metadata={"doc": text}, **kwargs)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on: typed, frozen and validated (`from_dict`).

    Each field's meaning is in its metadata (`norml train --help` lists them with their types
    and defaults); a run's `config.json` holds the resolved config. Build one with
    `norml.presets.resolve_config`, which applies the env's defaults and the presets.
    """

    # what to train
    env: str = _doc(
        "environment name (a registered name, or MODULE:NAME to import MODULE first)", default="point-shaped"
    )
    env_kwargs: EnvKwargs = _doc(
        "the env's options, name=value,... (e.g. reference_observation=true, sim_backend=mjx)", default=EnvKwargs()
    )
    algo: str = _doc("algorithm: " + ", ".join(ALGORITHM_NAMES), default="norml")
    seed: int = _doc("seed of everything (init, tasks, env noise, actions)", default=0)
    single_task: int = _doc(
        "train on held-out task i (of eval_tasks) alone: an oracle, the reward-trained ceiling; -1 = every task",
        default=-1,
    )
    iterations: int = _doc("outer (meta) iterations", default=1000)
    # batch
    num_tasks: int = _doc("tasks per meta-iteration (M)", default=10)
    rollouts_per_task: int = _doc("episodes per task for D_train and for D_test (K)", default=25)
    horizon: int = _doc("episode length limit H (reaching it is truncation)", default=10)
    discount: float = _doc("discount of the returns", default=0.9)
    # policy
    policy_hidden: tuple[int, ...] = _doc("hidden sizes of the policy mean MLP", default=(50, 50))
    policy_activation: Literal["tanh", "relu", "identity"] = _doc("policy hidden activation", default="tanh")
    policy_mean_squash: Literal["none", "tanh"] = _doc(
        "bound the policy mean: 'tanh' keeps it inside the action box [-1, 1] (the env clips actions)", default="none"
    )
    log_std_init: float = _doc("initial log standard deviation of the policy", default=0.0)
    shared_log_std: bool = _doc("one log-std for all action dims (the reference) instead of one each", default=False)
    init_std: float = _doc("std of the truncated-normal initial weights", default=0.1)
    # learned advantage
    advantage_hidden: tuple[int, ...] = _doc("hidden sizes of A_psi", default=(50, 50))
    advantage_activation: Literal["tanh", "relu", "identity"] = _doc("A_psi hidden activation", default="relu")
    advantage_inputs: Literal["transition", "delta", "delta_products"] = _doc(
        "A_psi's features: [s', s, a]; [s' - s, s, a]; or those and the products a_i (s' - s)_j", default="transition"
    )
    # inner step
    inner_lr_init: float = _doc("alpha: the inner learning rate (its initial value when learned)", default=0.1)
    inner_lr_type: Literal["fixed", "scalar", "per_parameter"] = _doc(
        "fixed alpha, one learned scalar, or Meta-SGD (learned per parameter)", default="fixed"
    )
    inner_surrogate: Literal["ratio", "logprob"] = _doc(
        "inner loss form: -A*exp(logp - sg(logp)) (the reference, adds a DiCE-like 2nd-order term) or -A*logp",
        default="logprob",
    )
    normalize_inner_advantages: bool = _doc("standardize MAML's inner reward advantages per task", default=False)
    first_order: bool = _doc("drop second-order terms (then A_psi receives no gradient)", default=False)
    presampling_weight: float = _doc(
        "weight of the outer gradient's pre-update sampling term (E-MAML): the score of D_train under theta times "
        "its task's adapted return, so that theta learns to explore for the step; 0 = the reference's gradient",
        default=0.0,
    )
    # outer step
    outer_lr: float = _doc("beta: Adam's learning rate", default=1e-3)
    lr_schedule: Literal["linear", "constant"] = _doc("linear decay to 0 over training, or constant", default="linear")
    ppo_clip: float = _doc("PPO clip range epsilon", default=0.2)
    ppo_epochs: int = _doc("PPO epochs per iteration (1 = the reference's single step)", default=1)
    ppo_minibatches: int = _doc("minibatches over tasks per epoch (must divide num_tasks)", default=1)
    normalize_outer_advantages: bool = _doc("standardize outer advantages per task", default=True)
    max_grad_norm: float = _doc("clip the meta-gradient's global norm (0 = off)", default=0.0)
    adam_b1: float = _doc("Adam beta1", default=0.9)
    adam_b2: float = _doc("Adam beta2", default=0.999)
    adam_eps: float = _doc("Adam epsilon", default=1e-8)
    # baseline
    baseline_ridge: float = _doc("ridge of the linear feature baseline", default=1e-5)
    whiten_baseline_targets: bool = _doc("standardize returns before the baseline fit", default=False)
    # evaluation and checkpoints
    eval_every: int = _doc("evaluate on the held-out tasks every N iterations and at the end (0 = never)", default=50)
    eval_tasks: int = _doc("held-out tasks per evaluation (K rollouts each, to adapt and to score)", default=20)
    checkpoint_every: int = _doc("checkpoint every N iterations (0 = only at the end)", default=100)
    keep_checkpoints: int = _doc("newest checkpoints kept (0 = all)", default=3)
    # logging
    tensorboard: bool = _doc("write TensorBoard event files to RUN_DIR/tensorboard", default=True)
    wandb_project: str = _doc("log to this Weights & Biases project (empty = off; needs wandb)", default="")
    profile_every: int = _doc(
        "every N iterations, time sampling / adaptation / outer update by running them separately (0 = off)", default=0
    )
    # execution
    iterations_per_call: int = _doc("iterations per compiled call (logging granularity)", default=10)

    def replace(self, **changes) -> TrainConfig:
        """A copy with the fields `changes` replaced (not validated: `from_dict(c.to_dict())` does that)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: tuples as lists, env_kwargs as an object."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, EnvKwargs):
                value = {k: list(v) if isinstance(v, tuple) else v for k, v in value}
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """The config of a stored dict (config.json's "config"), checked field by field."""
        if not isinstance(data, dict):
            raise ConfigError(f"a config must be an object of field: value pairs, got {type(data).__name__}")
        return validate(apply_overrides(cls(), data))

    @property
    def env_options(self) -> dict[str, Any]:
        """env_kwargs as a dict, for `norml.envs.make(config.env, **config.env_options)`."""
        return self.env_kwargs.as_dict()


FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in fields(TrainConfig))
_HINTS = typing.get_type_hints(TrainConfig)


def field_help() -> str:
    """One line per field: name, type, default and meaning."""
    lines = []
    for f in fields(TrainConfig):
        lines.append(f"  {f.name:<28} {_type_name(_HINTS[f.name]):<34} default {f.default!r}: {f.metadata['doc']}")
    return "\n".join(lines)


def _type_name(tp) -> str:
    if get_origin(tp) is Literal:
        return "{" + ",".join(get_args(tp)) + "}"
    if tp is EnvKwargs:
        return "name=value,..."
    if get_origin(tp) is tuple:
        return "int,int,..."
    return tp.__name__


def coerce(name: str, value: Any) -> Any:
    """Convert `value` (text from a command line, or a JSON/TOML value) to field `name`'s type."""
    if name not in _HINTS:
        raise ConfigError(f"unknown config field {name!r} (run 'norml train --help' for the list)")
    tp = _HINTS[name]
    try:
        return _coerce(tp, value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid value {value!r} for {name} ({_type_name(tp)}): {exc}") from None


def _env_value(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(_env_value(v) for v in value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"env option values must be numbers, booleans, text or lists of them, got {value!r}")


def _coerce_env_kwargs(value: Any) -> EnvKwargs:
    if isinstance(value, str):
        pairs = {}
        for item in (part for part in value.split(",") if part.strip()):
            if "=" not in item:
                raise ValueError(f"{item!r} is not of the form name=value")
            name, text = (t.strip() for t in item.split("=", 1))
            try:
                pairs[name] = json.loads(text)
            except json.JSONDecodeError:
                pairs[name] = text
        value = pairs
    elif isinstance(value, (list, tuple)) and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
        value = dict(value)
    if not isinstance(value, dict):
        raise TypeError("expected an object of option: value pairs, or name=value,...")
    for name in value:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"env option name {name!r} is not an identifier")
    return EnvKwargs(sorted((name, _env_value(v)) for name, v in value.items()))


def _coerce(tp, value):
    if tp is EnvKwargs:
        return _coerce_env_kwargs(value)
    if get_origin(tp) is Literal:
        if value not in get_args(tp):
            raise ValueError(f"expected one of {', '.join(get_args(tp))}")
        return value
    if get_origin(tp) is tuple:
        if isinstance(value, str):
            value = [v for v in value.replace("x", ",").split(",") if v.strip()] if value.strip() else []
        if not isinstance(value, (list, tuple)):
            raise TypeError("expected a list of integers")
        return tuple(_coerce(int, v) for v in value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise TypeError("expected true or false")
    if tp is int:
        if isinstance(value, bool):
            raise TypeError("expected an integer")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            return int(value.strip())
        raise TypeError("expected an integer")
    if tp is float:
        if isinstance(value, bool):
            raise TypeError("expected a number")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            return float(value.strip())
        raise TypeError("expected a number")
    if tp is str:
        if not isinstance(value, str):
            raise TypeError("expected a string")
        return value
    raise TypeError(f"unsupported field type {tp}")


def apply_overrides(config: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """`config` with the fields `overrides` (name -> a value or its text), each coerced to its field's type."""
    return config.replace(**{k: coerce(k, v) for k, v in overrides.items()})


def parse_assignments(items: list[str]) -> dict[str, str]:
    """['a=1', 'b=x'] -> {'a': '1', 'b': 'x'}."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form field=value")
        key, value = item.split("=", 1)
        out[key.strip().replace("-", "_")] = value
    return out


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Fields from a JSON or TOML file (safe parsers only: nothing in a file can run code)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config file {str(path)!r}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(
            f"config file {str(path)!r} is not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {exc}"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(path)!r} must hold an object of field: value pairs")
    for key in data:
        coerce(key, data[key])  # unknown fields and bad values fail here, naming the file's key
    return data


def validate(config: TrainConfig) -> TrainConfig:
    """Check ranges and consistency; raise ConfigError naming the first problem."""
    from norml import envs
    from norml.algorithms import ALGORITHMS

    def need(ok: bool, message: str):
        if not ok:
            raise ConfigError(message)

    try:
        envs.make(config.env, **config.env_options)  # cheap: simulators load on first use
    except envs.UnknownEnvError as exc:
        raise ConfigError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"env {config.env!r} with env_kwargs {config.env_options}: {exc}") from None
    need(config.algo in ALGORITHMS, f"unknown algorithm {config.algo!r}; choose one of: {', '.join(ALGORITHM_NAMES)}")
    for name in (
        "iterations",
        "num_tasks",
        "rollouts_per_task",
        "horizon",
        "ppo_epochs",
        "ppo_minibatches",
        "iterations_per_call",
    ):
        need(getattr(config, name) >= 1, f"{name} must be >= 1, got {getattr(config, name)}")
    need(config.seed >= 0, f"seed must be >= 0, got {config.seed}")
    for name in ("eval_every", "checkpoint_every", "keep_checkpoints", "profile_every"):
        need(getattr(config, name) >= 0, f"{name} must be >= 0, got {getattr(config, name)}")
    need(config.eval_tasks >= 1, f"eval_tasks must be >= 1, got {config.eval_tasks}")
    need(
        -1 <= config.single_task < config.eval_tasks,
        f"single_task must be -1 (every task) or a held-out task 0..{config.eval_tasks - 1}, got {config.single_task}",
    )
    for f in fields(config):
        v = getattr(config, f.name)
        if isinstance(v, float):
            need(math.isfinite(v), f"{f.name} must be finite, got {v}")
    need(0.0 <= config.discount <= 1.0, f"discount must be in [0, 1], got {config.discount}")
    need(config.outer_lr > 0, f"outer_lr must be > 0, got {config.outer_lr}")
    need(config.ppo_clip > 0, f"ppo_clip must be > 0, got {config.ppo_clip}")
    need(config.init_std > 0, f"init_std must be > 0, got {config.init_std}")
    need(config.baseline_ridge >= 0, f"baseline_ridge must be >= 0, got {config.baseline_ridge}")
    need(config.presampling_weight >= 0, f"presampling_weight must be >= 0 (0 = off), got {config.presampling_weight}")
    need(config.max_grad_norm >= 0, f"max_grad_norm must be >= 0 (0 = off), got {config.max_grad_norm}")
    need(0 <= config.adam_b1 < 1 and 0 <= config.adam_b2 < 1, "adam_b1 and adam_b2 must be in [0, 1)")
    need(config.adam_eps > 0, f"adam_eps must be > 0, got {config.adam_eps}")
    need(all(h >= 1 for h in config.policy_hidden), f"policy_hidden sizes must be >= 1, got {config.policy_hidden}")
    need(
        all(h >= 1 for h in config.advantage_hidden),
        f"advantage_hidden sizes must be >= 1, got {config.advantage_hidden}",
    )
    need(
        config.num_tasks % config.ppo_minibatches == 0,
        f"ppo_minibatches ({config.ppo_minibatches}) must divide num_tasks ({config.num_tasks})",
    )
    if not ALGORITHMS[config.algo].adapts:
        need(
            config.inner_lr_init == 0.0 and config.inner_lr_type == "fixed",
            "algo 'dr' takes no inner step: inner_lr_init must be 0 and inner_lr_type 'fixed'",
        )
        need(config.presampling_weight == 0.0, "algo 'dr' takes no inner step: presampling_weight must be 0")
    return config
