"""`norml figures`: figures and final-return summaries from run directories (see norml/figures/)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from norml.cli.common import add_rollout_counts_arg, rollout_counts


def add_parsers(sub) -> None:
    figures = sub.add_parser(
        "figures",
        help="draw figures (PNG, PDF, data as JSON, report.md) from run directories",
        description=(
            "Draw learning curves (mean and 95 % bootstrap band over seeds), the point agent's learned "
            "advantage against the action angle at each checkpoint, rollout trajectories with and without the "
            "offset, the half cheetah's pitch distribution and post-update return against adaptation rollouts, "
            "from the runs given. RUN_DIR is a run directory or a folder holding run directories one "
            "or two levels down; runs are grouped by (env, algo) and their seeds averaged; "
            "FIGDIR/summary.json and report.md give each seed's final held-out return with IQM, "
            "bootstrap CIs and the probability of improvement. Figures the "
            "runs cannot support are skipped, with the reason in FIGDIR/report.md. Train with "
            "keep_checkpoints=0 to draw the advantage at every checkpoint."
        ),
    )
    add_arguments(figures)
    figures.set_defaults(func=run)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add what `norml figures` takes to `parser`: RUN_DIR..., --out, --rollout-counts and --seed."""
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories or folders of runs")
    parser.add_argument("--out", required=True, metavar="FIGDIR", help="output folder (created if missing)")
    add_rollout_counts_arg(parser)
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the evaluation rollouts (default 0)")


def run(args, draw: Callable[..., dict] | None = None) -> int:
    """Draw the figures of `args` with `draw` (None: norml.figures.make_figures, which it is called
    as) and print what was written; exit code 0."""
    if draw is None:
        from norml.figures import make_figures

        draw = make_figures
    result = draw(args.run_dirs, args.out, rollout_counts(args), args.seed, log=print)
    print(
        f"{result['runs']} run(s): wrote {len(result['figures'])} figure(s) to {result['out']} "
        "(see report.md, summary.json)"
    )
    for name, files in result["figures"].items():
        print(f"  {name}: {', '.join(files)}")
    for line in result["skipped"]:
        print(f"  skipped {line}")
    return 0
