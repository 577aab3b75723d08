"""`norml experiment NAME`: everything one paper figure needs, then the figure.

An experiment is a list of (algorithm, seeds) trainings on one env with the presets, run as
vmapped multi-seed programs into `OUT/ALGO/seed_<s>/`, followed by `norml figures` on OUT.
Re-running the same command resumes: finished trainings are skipped, interrupted ones resume
from their checkpoints, missing ones start.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from norml.algorithms import ALGORITHM_NAMES
from norml.errors import NormlError

ALL = ALGORITHM_NAMES


@dataclass(frozen=True)
class Experiment:
    name: str
    figure: str  # what of the paper it reproduces
    env: str
    algos: tuple[str, ...]
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # 5 seeds: enough for an IQM and a bootstrap CI
    overrides: dict[str, Any] = field(default_factory=dict)


_KEEP_ALL = {"keep_checkpoints": 0, "checkpoint_every": 100}  # A_psi at several training iterations
# The reference's cartpole observation: with gym >= 0.10 its range normalization overflowed and
# the policy saw the velocities as constant -1 (shared/reference: which one the paper used is unknown).
_REFERENCE_OBSERVATION = {"env_kwargs": {"reference_observation": True}}

EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment("fig3a", "Fig. 3a: point agent, shaped reward, learning curves", "point-shaped", ALL),
        Experiment("fig3b", "Fig. 3b: learned advantage, shaped reward", "point-shaped", ("norml",), (0,), _KEEP_ALL),
        Experiment("fig3c", "Fig. 3c: point agent, sparse reward, learning curves", "point-sparse", ALL),
        Experiment("fig3d", "Fig. 3d: learned advantage, sparse reward", "point-sparse", ("norml",), (0,), _KEEP_ALL),
        Experiment(
            "fig4", "Fig. 4: trajectories of NoRML with and without offset", "point-shaped", ("norml", "maml-laf"), (0,)
        ),
        Experiment("fig5b", "Fig. 5b: cartpole with sensor bias, learning curves", "cartpole-sensor", ALL),
        Experiment(
            "fig5b-reference",
            "Fig. 5b with the reference's observation (velocities read as constant -1)",
            "cartpole-sensor",
            ALL,
            overrides=_REFERENCE_OBSERVATION,
        ),
        Experiment(
            "fig5b-dr-table",
            "Fig. 5b's DR with the hyperparameter table's values (beta 2e-4, log-std -4.0)",
            "cartpole-sensor",
            ("dr",),
            overrides={"outer_lr": 2e-4, "log_std_init": -4.0},
        ),
        Experiment("fig6a", "Fig. 6a: half cheetah with swapped hips, learning curves", "halfcheetah-motor", ALL),
        Experiment(
            "fig6b", "Fig. 6b: half cheetah pitch, fine-tuned NoRML vs DR", "halfcheetah-motor", ("norml", "dr"), (0,)
        ),
        Experiment(
            "fig7",
            "Fig. 7: half cheetah, post-update return vs adaptation rollouts",
            "halfcheetah-motor",
            ("norml", "maml"),
            (0,),
        ),
    )
}


class ExperimentError(NormlError, ValueError):
    """An unknown experiment name; the message lists the experiments."""


def _state_of(out: Path, seeds: tuple[int, ...], iterations: int) -> str:
    """'done', 'resume', 'start' or 'restart' (begun, no checkpoint yet) for one algorithm's seed directories."""
    from norml import run_dir

    steps = []
    for s in seeds:
        reached = run_dir.reached(run_dir.seed_dir(out, s))
        if reached is None:
            return "start" if not any(run_dir.seed_dir(out, t).exists() for t in seeds) else "restart"
        steps.append(reached)
    return "done" if min(steps) >= iterations else "resume"


def run_experiment(
    name: str,
    out_dir: str | Path | None = None,
    iterations: int | None = None,
    log: Callable[[str], None] = print,
    overrides: dict[str, Any] | None = None,
    seeds: tuple[int, ...] | None = None,
) -> dict:
    """Train what experiment `name` needs (resuming what exists) and draw its figures.

    `seeds` replaces the experiment's seeds (each algorithm trains them in one vmapped program).
    """
    from norml.figures import make_figures
    from norml.presets import resolve_config
    from norml.training.train import train_seeds

    if name not in EXPERIMENTS:
        raise ExperimentError(f"unknown experiment {name!r}; choose one of: {', '.join(EXPERIMENTS)}")
    exp = EXPERIMENTS[name]
    out = Path(out_dir or Path("experiments") / name)
    out.mkdir(parents=True, exist_ok=True)
    seeds = tuple(seeds or exp.seeds)
    extra = {**exp.overrides, **(overrides or {})}
    if iterations is not None:
        extra["iterations"] = iterations
    for algo in exp.algos:
        config = resolve_config(exp.env, algo, overrides=extra)
        target = out / algo
        state = _state_of(target, seeds, config.iterations)
        if state == "done":
            log(f"{algo}: done ({len(seeds)} seeds), skipped")
            continue
        log(
            f"{algo}: {'resuming' if state == 'resume' else 'training'} "
            f"{len(seeds)} seed(s) x {config.iterations} iterations"
        )
        # an interrupted start with no checkpoint yet is begun anew (force)
        train_seeds(config, list(seeds), target, force=state == "restart", resume=state == "resume")
    figures = make_figures([out], out / "figures", log=log)
    return {"experiment": name, "out": str(out), "figures": figures}
