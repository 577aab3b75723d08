"""`norml experiment NAME`: everything one paper figure needs, then the figure.

An experiment is a list of (algorithm, seeds) trainings on one env with the presets, run as
vmapped multi-seed programs into `OUT/ALGO/seed_<s>/`, followed by `norml paper-figures` on OUT
(`norml figures` with the paper's headings and solve thresholds, norml_paper.figures).
An experiment may also train oracles: `oracle-<i>` is DR with rewards on held-out task i alone
(config `single_task = i`), the ceiling of adaptation on that task, into `OUT/oracle-<i>/`.
Re-running the same command resumes: finished trainings are skipped, interrupted ones resume
from their checkpoints, missing ones start.

Over machines: a training unit is one (algorithm, seed) pair. `shard=(I, N)` trains only the
I-th (0-based) of N disjoint parts of the units (`shard_units`) and draws no figures; each
algorithm's seeds of the shard still train as one vmapped program, into the same
`OUT/ALGO/seed_<s>/` an unsharded run writes. A later pass without a shard skips every seed
already finished, resumes or starts the others, and draws the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from norml.algorithms import ALGORITHM_NAMES
from norml.config import TrainConfig
from norml.errors import NormlError

ALL = ALGORITHM_NAMES


class ExperimentError(NormlError, ValueError):
    """An unknown experiment name (the message lists the experiments), a shard that does not exist,
    rollout counts below 1, or training overrides for a training the experiment does not have."""


@dataclass(frozen=True)
class Experiment:
    """The trainings behind one paper figure or family: an env, its algorithms, seeds and oracles."""

    name: str
    figure: str  # what of the paper it reproduces
    env: str
    algos: tuple[str, ...]
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # 5 seeds: enough for an IQM and a bootstrap CI
    overrides: dict[str, Any] = field(default_factory=dict)
    oracles: tuple[int, ...] = ()  # held-out tasks that get an oracle (`oracle-<i>`)
    # config fields of one training only, over `overrides` (e.g. NoRML's inner learning rate)
    training_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self):
        unknown = set(self.training_overrides) - set(self.trainings)
        if unknown:  # a misspelt training would silently train without its fields
            raise ExperimentError(f"experiment {self.name!r} has no training {', '.join(sorted(unknown))}")

    @property
    def trainings(self) -> tuple[str, ...]:
        """The algorithms, then the oracles: the names of the experiment's folders."""
        return self.algos + tuple(oracle_name(i) for i in self.oracles)


ORACLE_PREFIX = "oracle-"


def oracle_name(task: int) -> str:
    """The folder (and figure label) of the oracle of held-out task `task`."""
    return f"{ORACLE_PREFIX}{task}"


def training_config(name: str) -> tuple[str, dict[str, Any]]:
    """An experiment's training name -> (the algorithm it trains, its extra config fields)."""
    if name.startswith(ORACLE_PREFIX):
        return "dr", {"single_task": int(name[len(ORACLE_PREFIX) :])}
    return name, {}


def experiment_config(exp: Experiment, name: str, extra: dict[str, Any] | None = None) -> TrainConfig:
    """The TrainConfig of training `name` (an algorithm or `oracle-<i>`) of `exp`: its algorithm's preset
    on `exp.env`, then `exp.overrides`, the training's own fields (`exp.training_overrides`), the
    caller's `extra` fields, and an oracle's held-out task."""
    from norml.presets import resolve_config

    algo, fields = training_config(name)
    overrides = {**exp.overrides, **exp.training_overrides.get(name, {}), **(extra or {}), **fields}
    return resolve_config(exp.env, algo, overrides=overrides)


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
        # beyond the paper: NoRML and DR on Gymnasium's v5 robots with their presets (norml.presets),
        # 100 iterations, and an oracle per held-out task (2 for a swap, 4 for a sensor family);
        # the adaptation figure splits post - pre into offset and inner step
        *(
            Experiment(
                family,
                f"beyond the paper: NoRML and DR on {family}, 100 iterations",
                family,
                ("norml", "dr"),
                (0, 1, 2),
                {"iterations": 100},
                oracles=tuple(range(4 if family.endswith("-sensor") else 2)),
            )
            # presets.LOCOMOTION_FAMILIES, spelled out: importing presets here would load JAX for
            # every `norml` command line (tests/paper/test_experiments.py checks that the two agree)
            for family in ("hopper-swap", "hopper-sensor", "walker-swap", "walker-sensor", "ant-swap")
        ),
        # beyond the paper: families that need adaptation (every actuator reversed in half the
        # tasks); the bounds (DR and the per-task oracles) train beside NoRML and MAML
        *(
            Experiment(
                family,
                f"beyond the paper: reward-free adaptation on {family}, against DR and per-task oracles",
                family,
                ("norml", "maml", "dr"),
                (0, 1, 2, 3, 4),
                {"iterations": 100},
                oracles=(0, 1),
            )
            for family in ("hopper-reverse", "walker-reverse", "ant-reverse", "halfcheetah-reverse")
        ),
        # beyond the paper: the setting under which NoRML closes more than half the gap on both
        # robots (results/hopper-reverse-alpha1, walker-reverse-alpha1): a fixed alpha of 1.0,
        # 300 iterations, DR and the oracles at the same budget
        *(
            Experiment(
                f"{family}-alpha1",
                f"beyond the paper: NoRML with a fixed alpha of 1.0 on {family} at 300 iterations, against DR, oracles",
                family,
                ("norml", "dr"),
                (0, 1, 2, 3, 4),
                {"iterations": 300, "checkpoint_every": 50},
                oracles=(0, 1),
                training_overrides={"norml": {"inner_lr_type": "fixed", "inner_lr_init": 1.0}},
            )
            for family in ("hopper-reverse", "walker-reverse")
        ),
        # beyond the paper: the setting under which NoRML reaches 450 on the velocity-less cartpole
        # in 5 of 5 seeds (results/cartpole-discount): Meta-SGD from 0.1, a discount of 0.99
        Experiment(
            "cartpole-discount",
            "beyond the paper: NoRML on the velocity-less cartpole, alpha from 0.1, discount 0.99, 2000 iterations",
            "cartpole-sensor",
            ("norml",),
            (0, 1, 2, 3, 4),
            {
                **_REFERENCE_OBSERVATION,
                "inner_lr_init": 0.1,
                "discount": 0.99,
                "iterations": 2000,
                "checkpoint_every": 100,
            },
        ),
    )
}


Unit = tuple[str, int]  # one training of an experiment: (algorithm, seed)


def experiment_units(exp: Experiment, seeds: Sequence[int] | None = None) -> list[Unit]:
    """Every (training, seed) of `exp` (with `seeds` replacing its seeds), sorted; a training is an
    algorithm or an oracle (`oracle-<i>`)."""
    return sorted((name, s) for name in exp.trainings for s in (seeds or exp.seeds))


def shard_units(units: Sequence[Unit], index: int, count: int) -> list[Unit]:
    """The `index`-th (0-based) of `count` disjoint parts of `units`: round-robin over the sorted units.

    A pure function of the units and `count`: shards 0..count-1 together hold every unit exactly
    once, and their sizes differ by at most one (a shard is empty when count > len(units)).
    """
    if count < 1 or not 0 <= index < count:
        raise ExperimentError(f"shard {index}/{count} does not exist: need 0 <= I < N and N >= 1 (0-based I)")
    ordered = sorted(set(units))
    if len(ordered) != len(units):
        raise ExperimentError("the units to shard must be distinct")
    return ordered[index::count]


def _seed_plan(
    target: Path, seeds: Sequence[int], iterations: int
) -> tuple[list[int], list[tuple[int | None, list[int]]]]:
    """One algorithm's seeds: (those finished, groups of the others that train together).

    A group is (the checkpoint iteration its seeds resume from, its seeds), or (None, seeds) for
    seeds with no checkpoint (never begun, or begun and cut before one: started anew). Seeds of
    one vmapped program resume from one common iteration, so a finished seed is never put back
    into training, and seeds cut at different iterations resume in separate programs.
    """
    from norml import run_dir

    done: list[int] = []
    groups: dict[int | None, list[int]] = {}
    for s in seeds:
        reached = run_dir.reached(run_dir.seed_dir(target, s))
        if reached is not None and reached >= iterations:
            done.append(s)
        else:
            groups.setdefault(reached, []).append(s)
    return done, sorted(groups.items(), key=lambda group: -1 if group[0] is None else group[0])


def _names(seeds: Sequence[int]) -> str:
    return ", ".join(map(str, seeds))


def run_experiment(
    name: str,
    out_dir: str | Path | None = None,
    iterations: int | None = None,
    log: Callable[[str], None] = print,
    overrides: dict[str, Any] | None = None,
    seeds: tuple[int, ...] | None = None,
    shard: tuple[int, int] | None = None,
    devices: int | None = None,
    rollout_counts: tuple[int, ...] | None = None,
) -> dict:
    """Train what experiment `name` needs (resuming what exists) and draw its figures.

    `seeds` replaces the experiment's seeds (each algorithm trains them in one vmapped program).
    `shard=(I, N)` trains only `shard_units(units, I, N)` and draws nothing; every shard and the
    final pass must be given the same `seeds`, `iterations` and `overrides`. Each training runs
    over `devices` (see norml.parallel; None: all); in a multi-process run every process calls
    this, process 0 alone logs, writes and draws. `rollout_counts` are the K of the
    rollout-count figure (None: norml.figures.DEFAULT_ROLLOUT_COUNTS, the paper's).
    Returns {"experiment", "out", "figures", "shard", "units" (this pass's), "trained"}.
    """
    from norml import parallel
    from norml.figures import FiguresError, rollout_counts_or_default
    from norml.training.train import train
    from norml_paper.figures import make_paper_figures

    writer = parallel.is_writer()
    log = log if writer else _quiet

    if name not in EXPERIMENTS:
        raise ExperimentError(f"unknown experiment {name!r}; choose one of: {', '.join(EXPERIMENTS)}")
    exp = EXPERIMENTS[name]
    try:  # checked before hours of training, not when the figures are drawn
        counts = rollout_counts_or_default(rollout_counts)
    except FiguresError as exc:
        raise ExperimentError(str(exc)) from None
    out = Path(out_dir or Path("experiments") / name)
    seeds = tuple(seeds or exp.seeds)
    units = experiment_units(exp, seeds)
    total = len(units)
    if shard is not None:
        units = shard_units(units, *shard)
    result: dict[str, Any] = {
        "experiment": name,
        "out": str(out),
        "figures": [],
        "shard": shard,
        "units": units,
        "trained": [],
    }
    if not units:
        assert shard is not None
        log(f"shard {shard[0]}/{shard[1]}: no trainings (the experiment has {total}), nothing to do")
        return result
    if writer:
        out.mkdir(parents=True, exist_ok=True)
    extra = dict(overrides or {})  # the caller's fields, over the experiment's
    if iterations is not None:
        extra["iterations"] = iterations
    for algo in exp.trainings:
        algo_seeds = [s for a, s in units if a == algo]
        if not algo_seeds:
            continue
        config = experiment_config(exp, algo, extra)
        target = out / algo
        done, groups = _seed_plan(target, algo_seeds, config.iterations)
        parallel.barrier(f"norml-experiment-{algo}-planned")  # every process planned from the same files
        if not groups:
            log(f"{algo}: done ({len(done)} seeds), skipped")
            continue
        if done:
            log(f"{algo}: seed(s) {_names(done)} done, skipped")
        for reached, group in groups:
            what = "training" if reached is None else f"resuming from iteration {reached}"
            log(f"{algo}: {what} {len(group)} seed(s) ({_names(group)}) x {config.iterations} iterations")
            # seeds with no checkpoint yet begin anew (force); the others resume together
            configs = [config.replace(seed=s) for s in group]
            train(configs, target, force=reached is None, resume=reached is not None, devices=devices)
            result["trained"].extend((algo, s) for s in group)
    if shard is not None:
        log(
            f"shard {shard[0]}/{shard[1]}: {len(units)} of {total} trainings in {out}; "
            "no figures (a pass without --shard draws them)"
        )
        return result
    if writer:
        result["figures"] = make_paper_figures([out], out / "figures", rollout_counts=counts, log=log)
    return result


def _quiet(message: str) -> None:
    """The log of processes other than process 0: nothing."""
