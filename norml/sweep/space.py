"""The search space of `norml sweep`: the swept fields, their ranges, and the samplers.

Optuna is an optional dependency, imported (by `import_optuna`) only when a sweep runs.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

from norml.config import TrainConfig
from norml.errors import NormlError

SWEPT = ("outer_lr", "inner_lr_init", "log_std_init")
INSTALL_HINT = "norml sweep needs Optuna: pip install 'norml[sweep]' (or pip install optuna)"


class SweepError(NormlError, ValueError):
    """A sweep that cannot start (printed as one `norml: error:` line, exit 2)."""


def import_optuna() -> Any:  # the optuna module (an optional dependency)
    """The `optuna` module; a SweepError saying how to install it when it is missing."""
    try:
        import optuna
    except ImportError:
        raise SweepError(INSTALL_HINT) from None
    return optuna


@dataclass(frozen=True)
class Range:
    """The range of one swept field: `low` to `high`, log-uniform if `log`, else uniform."""

    name: str
    low: float
    high: float
    log: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: name, low, high, log."""
        return {"name": self.name, "low": self.low, "high": self.high, "log": self.log}


def default_space(config: TrainConfig) -> dict[str, Range]:
    """The paper's three hyperparameters around `config`'s values: beta and alpha log-uniform over
    value/10 .. value*10, the initial log-std uniform over value-1.5 .. value+1.5. Algorithms that
    take no inner step (dr) keep alpha = 0."""
    from norml.algorithms import ALGORITHMS

    space = {"outer_lr": Range("outer_lr", config.outer_lr / 10, config.outer_lr * 10, True)}
    if ALGORITHMS[config.algo].adapts and config.inner_lr_init > 0:
        space["inner_lr_init"] = Range("inner_lr_init", config.inner_lr_init / 10, config.inner_lr_init * 10, True)
    space["log_std_init"] = Range("log_std_init", config.log_std_init - 1.5, config.log_std_init + 1.5, False)
    return space


def _swept(name: str, space: dict[str, Range], where: str) -> Range:
    """`space[name]`, or the error saying why `name` is not swept here."""
    if name not in SWEPT:
        raise SweepError(f"{where}: only {', '.join(SWEPT)} are swept")
    if name not in space:
        raise SweepError(
            f"{where}: {name} is not swept here "
            f"(held fixed by the algorithm, or given as a field: --{name.replace('_', '-')} on the command line)"
        )
    return space[name]


def make_range(name: str, low: float, high: float, space: dict[str, Range]) -> Range:
    """Another range LOW..HIGH for the swept field `name` of `space`, on that field's scale (log for
    the learning rates)."""
    where = f"range {name}={low:g}:{high:g}"
    log = _swept(name, space, where).log
    if not (math.isfinite(low) and math.isfinite(high) and low < high) or (log and low <= 0):
        raise SweepError(f"{where}: needs finite LOW < HIGH{' and LOW > 0 (log scale)' if log else ''}")
    return Range(name, float(low), float(high), log)


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """'outer_lr=1e-4:1e-2' (the command line's --range) -> ('outer_lr', (1e-4, 1e-2)), a
    `run_study` range (checked against the search space there, by `make_range`)."""
    name, sep, bounds = text.partition("=")
    if not sep or bounds.count(":") != 1:
        raise SweepError(f"--range {text!r} is not of the form FIELD=LOW:HIGH")
    try:
        low, high = (float(v) for v in bounds.split(":"))
    except ValueError:
        raise SweepError(f"--range {text!r}: LOW and HIGH must be numbers") from None
    return name.strip().replace("-", "_"), (low, high)


def _distributions(optuna, space: dict[str, Range]) -> dict[str, Any]:
    return {r.name: optuna.distributions.FloatDistribution(r.low, r.high, log=r.log) for r in space.values()}


def make_sampler(kind: str, seed: int, worker: int):
    """`random`: every trial's parameters depend only on (seed, trial number), so a sweep samples
    the same points with any number of workers. `tpe`: Optuna's TPE with the constant liar for
    parallel workers, seeded per worker (a parallel TPE sweep is not reproducible)."""
    optuna = import_optuna()
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed * 1009 + worker, constant_liar=True)

    base_sampler: Any = optuna.samplers.BaseSampler  # a class from the optional optuna module

    class TrialSeededRandomSampler(base_sampler):
        def infer_relative_search_space(self, study, trial):
            return {}

        def sample_relative(self, study, trial, search_space):
            return {}

        def sample_independent(self, study, trial, param_name, param_distribution):
            sub_seed = zlib.crc32(f"{seed}/{trial.number}/{param_name}".encode())
            return optuna.samplers.RandomSampler(seed=sub_seed).sample_independent(
                study, trial, param_name, param_distribution
            )

    return TrialSeededRandomSampler()
