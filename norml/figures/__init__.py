"""`norml figures`: learning curves, the paper's kinds of figure and final-return summaries, from run directories.

Every figure is computed first as plain data (a dict, written as FIGDIR/NAME.json; the pitch's
per-step data as NAME.json.gz, which `read_figure_data` reads like the rest), then drawn
with matplotlib's Agg backend as FIGDIR/NAME.png and NAME.pdf; FIGDIR/report.md holds the
numbers behind each figure as tables, and a line for each figure the run set cannot support.

  learning_curves_ENV     held-out post-adaptation return (eval_post_return) against iteration, mean
                          over seeds with a 95 % bootstrap band, one line per algorithm (Figs. 3a, 3c, 5b, 6a)
  advantage_ENV           A_psi(s=(0,0), a=(cos w, sin w), s') with s' from the task phi = 0 against w
                          in degrees (Cartesian, with zero line) at the run's checkpoints (envs with the
                          figure kind "point-advantage", norml/maml-laf; Figs. 3b, 3d, which are polar)
  trajectories_ENV        10 trajectories of the meta-policy, meta + offset and the fine-tuned
                          policy on phi = 0, for norml and maml-laf ("point-trajectories"; Fig. 4)
  pitch_ENV               body pitch of the adapted policies' rollouts, norml against dr ("pitch"; Fig. 6b;
                          its data, every step's pitch, gzip-compressed: pitch_ENV.json.gz)
  film_strips_ENV         frames of one deterministic episode of each adapted policy on the swapped
                          task, a row for norml and one for dr, rendered offscreen ("pitch"; Fig. 6c)
  rollout_counts_ENV      post-update return against the number of adaptation rollouts, norml
                          against maml, from the latest checkpoints on held-out tasks (Fig. 7)
  summary.json            final eval_post_return per seed of every (env, algo) group, with IQM,
                          bootstrap CIs, P(NoRML > X) and, given solve thresholds, solve
                          fractions (norml/figures/summary.py)

Which figures an env gets comes from its registration (`norml.envs.spec(env).figures`): every
env, a user env too, gets the learning curves, the rollout counts and the summary.

Bands over seeds are per-point percentile-bootstrap CIs of the mean (norml/statistics.py); they
stay within the seeds' range, so within the attainable returns. One seed: no band.

The package: `runs` (finding and reading run directories), `data` (each figure's data),
`plots` (drawing), `report` (report.md and summary.json), `summary` (final returns over seeds)
and `specs` (the table of figures, SPECS, that make_figures walks unless given its own).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from norml.figures.data import (
    ADVANTAGE_ANGLES,
    BAND,
    DEFAULT_ROLLOUT_COUNTS,
    MAX_ADVANTAGE_CHECKPOINTS,
    TRAJECTORIES,
    Learners,
    advantage_data,
    learning_curve_data,
    pitch_data,
    rollout_count_data,
    rollout_counts_or_default,
    trajectory_data,
)
from norml.figures.plots import (
    COLORS,
    PANEL_TITLES,
    draw_advantage,
    draw_learning_curves,
    draw_pitch,
    draw_rollout_counts,
    draw_trajectories,
)
from norml.figures.report import (
    opening_lines,
    prepare_out,
    read_figure_data,
    skipped_lines,
    summary_lines,
    write_json,
)
from norml.figures.runs import ALGO_ORDER, FiguresError, Run, by_env, find_runs, group_runs, load_run, paper_name
from norml.figures.specs import SPECS, FigureSpec, Job, applies, figure_kinds
from norml.figures.summary import SolveThresholds
from norml.fsutil import write_text_atomic


def make_figures(
    paths: list[str | Path],
    out: str | Path,
    rollout_counts: Sequence[int] | None = None,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
    specs: Sequence[FigureSpec] = SPECS,
    solve_thresholds: SolveThresholds | None = None,
) -> dict:
    """Draw every figure of `specs` the runs under `paths` support into `out`.

    `rollout_counts`: the K of the rollout-count figure (None: DEFAULT_ROLLOUT_COUNTS, the paper's).
    `specs`: the figures, in report.md's order. `solve_thresholds`: env -> (the final return that
    solves it, where that comes from); with them summary.json and report.md give each seed's
    solved flag and each group's solve fraction, without them neither.
    Returns {"out", "runs" (how many), "figures": {name: files}, "summary", "skipped": [lines]}.
    """
    counts = rollout_counts_or_default(rollout_counts)  # before any run is read
    log = log or (lambda message: None)
    runs = find_runs(paths)
    out = prepare_out(out)
    groups = by_env(runs)
    kinds = {env: figure_kinds(env) for env in groups}
    learners = Learners()
    figures: dict[str, list[str]] = {}
    skipped: list[str] = []
    report = opening_lines(runs, seed) + summary_lines(out, groups, solve_thresholds)
    for spec in specs:
        report += [f"## {spec.title}", ""]
        supported = False
        for env, env_groups in groups.items():
            if not applies(spec, kinds[env]):
                continue
            job = Job(env, env_groups, learners, seed, counts)
            selection = spec.select(job)
            if selection is None:
                continue
            supported = True
            name = f"{spec.name}_{env.rpartition(':')[2]}"  # MODULE:NAME -> a file name without ':'
            report += selection.notes
            if selection.skip is not None:
                skipped.append(f"{name}: {selection.skip}")
                report += [f"- skipped {name}: {selection.skip}", ""]
                continue
            log(f"drawing {name}{selection.detail}")
            data = spec.compute(job, selection.chosen)
            figures[name] = spec.draw(data, out, name) + [write_json(out, name, data, spec.compressed)]
            report += spec.report(data, name)
        if not supported and spec.unsupported is not None:
            skipped.append(f"{spec.name}: {spec.unsupported}")
            report += [f"- skipped: {spec.unsupported}", ""]
    write_text_atomic(out / "report.md", "\n".join(report + skipped_lines(skipped)))
    return {"out": str(out), "runs": len(runs), "figures": figures, "summary": "summary.json", "skipped": skipped}


__all__ = [
    "ADVANTAGE_ANGLES",
    "ALGO_ORDER",
    "BAND",
    "COLORS",
    "DEFAULT_ROLLOUT_COUNTS",
    "MAX_ADVANTAGE_CHECKPOINTS",
    "PANEL_TITLES",
    "SPECS",
    "TRAJECTORIES",
    "FigureSpec",
    "FiguresError",
    "Job",
    "Learners",
    "Run",
    "SolveThresholds",
    "advantage_data",
    "draw_advantage",
    "draw_learning_curves",
    "draw_pitch",
    "draw_rollout_counts",
    "draw_trajectories",
    "figure_kinds",
    "find_runs",
    "group_runs",
    "learning_curve_data",
    "load_run",
    "make_figures",
    "paper_name",
    "pitch_data",
    "read_figure_data",
    "rollout_count_data",
    "rollout_counts_or_default",
    "trajectory_data",
]
