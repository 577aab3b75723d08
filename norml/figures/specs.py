"""The table of figures: what each needs, how its data is computed, drawn and reported.

`make_figures` walks its specs (SPECS by default; a caller may pass its own, say with other
report.md headings through `dataclasses.replace`) in order (one report.md section each) and, within a spec, the envs of
the runs in name order. A spec with a `kind` is drawn only for envs whose registration lists
that figure kind (`norml.envs.spec(env).figures`, among `norml.envs.FIGURE_KINDS`); a spec
without one is drawn for every env, user envs registered from outside norml included.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from norml import envs
from norml.algorithms import ALGORITHMS
from norml.figures import adaptation, data, film, plots, report
from norml.figures.runs import FiguresError, Run, first_with_checkpoint, has_checkpoint


@dataclass(frozen=True)
class Job:
    """One figure for one env: the env's runs (algo -> seeds) and what evaluations need."""

    env: str
    groups: dict[str, list[Run]]
    learners: data.Learners
    seed: int
    rollout_counts: tuple[int, ...]


@dataclass(frozen=True)
class Selection:
    """The runs a figure is drawn from for one env, or why it is not drawn (`skip`)."""

    chosen: Any = None  # what the spec's compute gets
    notes: list[str] = field(default_factory=list)  # report.md lines before the env's section
    skip: str | None = None  # the env's runs bear on the figure but cannot support it
    detail: str = ""  # added to the "drawing NAME" log line


@dataclass(frozen=True)
class FigureSpec:
    """One figure: files NAME_ENV.png, .pdf and .json (or .json.gz) and a section of report.md."""

    name: str
    kind: str | None  # the env figure kind it needs (envs.FIGURE_KINDS); None: every env
    title: str  # report.md's section heading
    select: Callable[[Job], Selection | None]  # None: the env's runs do not bear on it
    compute: Callable[[Job, Any], dict]  # (job, selection.chosen) -> the figure data
    draw: Callable[[dict, Path, str], list[str]]  # (data, out, name) -> the files written
    report: Callable[[dict, str], list[str]]  # (data, name) -> the env's report.md section
    unsupported: str | None = None  # report.md's skip line when no env bears on it (None: no line)
    compressed: bool = False  # the data goes to NAME_ENV.json.gz (large per-step data), not .json


def figure_kinds(env: str) -> frozenset[str]:
    """The extra figure kinds the registration of `env` lists (MODULE:NAME imports MODULE)."""
    try:
        return envs.spec(env).figures
    except envs.UnknownEnvError as exc:
        raise FiguresError(str(exc)) from None


def applies(spec: FigureSpec, kinds: frozenset[str]) -> bool:
    """Whether figure `spec` applies to an env with the figure `kinds` (every env gets those of kind None)."""
    return spec.kind is None or spec.kind in kinds


# ---------------------------------------------------------------------------------- selections
def _select_learning_curves(job: Job) -> Selection:
    if not any(r.metrics for runs in job.groups.values() for r in runs):
        return Selection(skip=f"no metrics rows in the {job.env} runs")
    return Selection(job.groups)


def _select_advantage(job: Job) -> Selection | None:
    candidates = [r for runs in job.groups.values() for r in runs if ALGORITHMS[r.algo].learned_advantage]
    if not candidates:
        return None
    usable = [r for r in candidates if has_checkpoint(r)]
    notes = [f"- {r.label} (`{r.name}`): no checkpoints, left out" for r in candidates if r not in usable]
    if not usable:
        return Selection(notes=notes, skip=f"no checkpoints in the {job.env} norml/maml-laf runs")
    return Selection(usable, notes)


def _select_lowest_seeds(algos: tuple[str, ...]) -> Callable[[Job], Selection | None]:
    """algo -> the lowest seed with a checkpoint of each of `algos`; None if none has one."""

    def select(job: Job) -> Selection | None:
        chosen = first_with_checkpoint(job.groups, algos)
        return Selection(chosen) if chosen else None

    return select


def _select_rollout_counts(job: Job) -> Selection | None:
    counted = {algo: [r for r in job.groups.get(algo, []) if has_checkpoint(r)] for algo in data.ROLLOUT_COUNT_ALGOS}
    counted = {algo: runs for algo, runs in counted.items() if runs}
    if not counted:
        return None
    return Selection(counted, detail=f" (K = {', '.join(map(str, job.rollout_counts))})")


def _select_adaptation(job: Job) -> Selection | None:
    chosen = adaptation.adapting_groups(job.groups)
    return Selection(chosen) if chosen else None


# ---------------------------------------------------------------------------------- computations
def _learning_curves(job: Job, groups: dict[str, list[Run]]) -> dict:
    return data.learning_curve_data(job.env, groups)


def _advantage(job: Job, runs: list[Run]) -> dict:
    return {"figure": "advantage", "env": job.env, "runs": [data.advantage_data(r, job.learners) for r in runs]}


def _trajectories(job: Job, chosen: dict[str, Run]) -> dict:
    runs = [data.trajectory_data(r, job.learners, job.seed) for r in chosen.values()]
    return {"figure": "trajectories", "env": job.env, "seed": job.seed, "runs": runs}


def _pitch(job: Job, chosen: dict[str, Run]) -> dict:
    return data.pitch_figure_data(job.env, chosen, job.learners, job.seed)


def _film_strips(job: Job, chosen: dict[str, Run]) -> dict:
    return film.film_strip_figure_data(job.env, chosen, job.learners, job.seed)


def _adaptation(job: Job, chosen: dict[str, list[Run]]) -> dict:
    return adaptation.adaptation_data(job.env, {**job.groups, **chosen}, job.seed)


def _rollout_counts(job: Job, counted: dict[str, list[Run]]) -> dict:
    return data.rollout_count_data(job.env, counted, job.learners, job.rollout_counts, job.seed)


SPECS: tuple[FigureSpec, ...] = (
    FigureSpec(
        "learning_curves",
        None,
        "Learning curves",
        _select_learning_curves,
        _learning_curves,
        plots.draw_learning_curves,
        report.learning_curve_lines,
    ),
    FigureSpec(
        "advantage",
        "point-advantage",
        "Learned advantage against the action angle (drawn Cartesian)",
        _select_advantage,
        _advantage,
        plots.draw_advantage,
        report.advantage_lines,
        "no point-agent runs with a learned advantage (norml, maml-laf)",
    ),
    FigureSpec(
        "trajectories",
        "point-trajectories",
        "Trajectories with and without the offset",
        _select_lowest_seeds(data.TRAJECTORY_ALGOS),
        _trajectories,
        plots.draw_trajectories,
        report.trajectory_lines,
        "no point-agent norml or maml-laf runs with checkpoints",
    ),
    FigureSpec(
        "pitch",
        "pitch",
        "Body pitch, fine-tuned NoRML vs DR",
        _select_lowest_seeds(data.PITCH_ALGOS),
        _pitch,
        plots.draw_pitch,
        report.pitch_lines,
        "no half-cheetah norml or dr runs with checkpoints",
        compressed=report.PITCH_COMPRESSED,
    ),
    FigureSpec(
        "film_strips",
        "pitch",
        "Gait on the swapped task, film strips of fine-tuned NoRML vs DR",
        _select_lowest_seeds(data.PITCH_ALGOS),
        _film_strips,
        film.draw_film_strips,
        film.film_strip_lines,
        "no half-cheetah norml or dr runs with checkpoints",
    ),
    FigureSpec(
        "rollout_counts",
        None,
        "Post-update return against adaptation rollouts, NoRML vs MAML",
        _select_rollout_counts,
        _rollout_counts,
        plots.draw_rollout_counts,
        report.rollout_count_lines,
        "no norml or maml runs with checkpoints",
    ),
    FigureSpec(
        "adaptation",
        None,
        "Reward-free adaptation between DR and the oracles: cross-task matrices and the gap closed",
        _select_adaptation,
        _adaptation,
        adaptation.draw_adaptation,
        adaptation.adaptation_lines,
        "no runs of an adapting algorithm with checkpoints",
    ),
)
