"""`norml figures`: the paper's figures from run directories (see norml/figures.py)."""

from __future__ import annotations

from norml.cli.common import add_rollout_counts_arg, rollout_counts


def add_parsers(sub) -> None:
    figures = sub.add_parser(
        "figures",
        help="draw the paper's figures (PNG, PDF, data as JSON, report.md) from run directories",
        description=(
            "Draw learning curves (mean and 95 % bootstrap band over seeds), the point agent's learned "
            "advantage against the action angle at each checkpoint, rollout trajectories with and without the "
            "offset, the half cheetah's pitch distribution and post-update return against adaptation rollouts, "
            "from the runs given. RUN_DIR is a run directory or a folder holding run directories one "
            "or two levels down; runs are grouped by (env, algo) and their seeds averaged; "
            "FIGDIR/summary.json and report.md give each seed's final held-out return with IQM, "
            "bootstrap CIs, solve fractions and the probability of improvement. Figures the "
            "runs cannot support are skipped, with the reason in FIGDIR/report.md. Train with "
            "keep_checkpoints=0 to draw the advantage at every checkpoint."
        ),
    )
    figures.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories or folders of runs")
    figures.add_argument("--out", required=True, metavar="FIGDIR", help="output folder (created if missing)")
    add_rollout_counts_arg(figures)
    figures.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the evaluation rollouts (default 0)")
    figures.set_defaults(func=run)


def run(args) -> int:
    from norml.figures import make_figures

    result = make_figures(args.run_dirs, args.out, rollout_counts(args), args.seed, log=print)
    print(
        f"{result['runs']} run(s): wrote {len(result['figures'])} figure(s) to {result['out']} "
        "(see report.md, summary.json)"
    )
    for name, files in result["figures"].items():
        print(f"  {name}: {', '.join(files)}")
    for line in result["skipped"]:
        print(f"  skipped {line}")
    return 0
