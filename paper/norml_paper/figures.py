"""The paper's rules for `norml figures`: report.md's headings that name the paper's figures, and
the solve thresholds behind each seed's "solved" and each group's solve fraction.

`make_paper_figures` is `norml.figures.make_figures` with both: what `norml experiment` draws
and `norml paper-figures` runs. The claims (norml_paper.claims) use the same thresholds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

from norml.figures import SPECS, FigureSpec, SolveThresholds, make_figures

# A seed solves a task when its final held-out return is >= the threshold; envs without one
# (the half cheetah) get no solve fraction.
SOLVE_THRESHOLDS: SolveThresholds = {
    "point-sparse": (-2.0, "issue 10's target for the sparse point task"),
    "point-shaped": (
        -1.0,
        "the paper, section 6: with the offset curves reach 'as high as -0.4', without it none above -1",
    ),
    "cartpole-sensor": (495.0, "500 is the maximum return (balanced for all 500 steps)"),
}

# figure spec name -> report.md's heading, naming the figures of the paper it reproduces
FIGURE_TITLES = {
    "learning_curves": "Learning curves (Figs. 3a, 3c, 5b, 6a)",
    "advantage": "Learned advantage against the action angle (Figs. 3b, 3d; drawn Cartesian, not polar)",
    "trajectories": "Trajectories with and without the offset (Fig. 4)",
    "pitch": "Half cheetah body pitch, fine-tuned NoRML vs DR (Fig. 6b)",
    "film_strips": "Half cheetah gait with swapped hips, film strips of fine-tuned NoRML vs DR (Fig. 6c)",
    "rollout_counts": "Post-update return against adaptation rollouts, NoRML vs MAML (Fig. 7)",
}


def paper_specs(specs: Sequence[FigureSpec] = SPECS) -> tuple[FigureSpec, ...]:
    """`specs` (norml's figures by default), each with its FIGURE_TITLES heading where it has one."""
    return tuple(dataclasses.replace(s, title=FIGURE_TITLES.get(s.name, s.title)) for s in specs)


PAPER_SPECS = paper_specs()


def make_paper_figures(
    paths: list[str | Path],
    out: str | Path,
    rollout_counts: Sequence[int] | None = None,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict:
    """`norml.figures.make_figures(paths, out, rollout_counts, seed, log)` with PAPER_SPECS and
    SOLVE_THRESHOLDS; returns what make_figures returns."""
    return make_figures(paths, out, rollout_counts, seed, log, specs=PAPER_SPECS, solve_thresholds=SOLVE_THRESHOLDS)
