"""`norml figures`: the paper's figures from run directories (see norml/figures.py)."""

from __future__ import annotations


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
    figures.add_argument(
        "--rollout-counts",
        default="1,2,5,10,25,50",
        metavar="K,K,...",
        help="adaptation rollouts of the rollout-count figure (default 1,2,5,10,25,50)",
    )
    figures.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the evaluation rollouts (default 0)")
    claims = sub.add_parser(
        "claims",
        help="check the paper's section-6 claims on committed experiment results (a markdown table)",
        description=(
            "Read RESULTS/<experiment>/ (from `norml experiment NAME --out RESULTS/NAME`) and print one row per "
            "claim of the paper's section 6: what the paper reports, norml's final held-out returns (IQM, 95 % "
            "stratified-bootstrap CI, seeds) and the verdict. --readme FILE replaces the table between FILE's "
            "claims markers."
        ),
    )
    claims.add_argument("results", metavar="RESULTS", help="folder of experiment folders (e.g. results/)")
    claims.add_argument("--readme", metavar="FILE", help="write the table between this file's claims markers")


def run_figures(args) -> int:
    from norml.cli import CliError
    from norml.figures import FiguresError, make_figures

    try:
        counts = tuple(int(k) for k in args.rollout_counts.split(","))
    except ValueError:
        raise CliError(
            f"--rollout-counts must be a comma-separated list of integers, got {args.rollout_counts!r}"
        ) from None
    if not counts or min(counts) < 1:
        raise CliError(f"--rollout-counts must be integers >= 1, got {args.rollout_counts!r}")
    try:
        result = make_figures(args.run_dirs, args.out, counts, args.seed, log=print)
    except FiguresError as exc:
        raise CliError(str(exc)) from None
    print(
        f"{result['runs']} run(s): wrote {len(result['figures'])} figure(s) to {result['out']} "
        "(see report.md, summary.json)"
    )
    for name, files in result["figures"].items():
        print(f"  {name}: {', '.join(files)}")
    for line in result["skipped"]:
        print(f"  skipped {line}")
    return 0


def run_claims(args) -> int:
    from pathlib import Path

    from norml.claims import claims_table, markdown, write_readme_section
    from norml.cli import CliError

    if not Path(args.results).is_dir():
        raise CliError(f"results folder {args.results!r} does not exist")
    from norml.figures import FiguresError

    try:
        lines = markdown(claims_table(args.results))
    except FiguresError as exc:
        raise CliError(str(exc)) from None
    if args.readme:
        try:
            write_readme_section(args.readme, lines)
        except (OSError, ValueError) as exc:
            raise CliError(str(exc)) from None
        print(f"wrote {len(lines) - 2} claims into {args.readme}")
    else:
        print("\n".join(lines))
    return 0
