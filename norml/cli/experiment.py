"""`norml experiment NAME`: run everything one paper figure needs, then draw it (see norml/experiments.py)."""

from __future__ import annotations

from norml.cli.common import parse_seeds, require_positive


def add_parsers(sub) -> None:
    from norml.experiments import EXPERIMENTS

    exp = sub.add_parser(
        "experiment",
        help="run everything one paper figure needs, then draw it (resumable)",
        description="Experiments: " + "; ".join(f"{e.name} = {e.figure}" for e in EXPERIMENTS.values()),
    )
    exp.add_argument("name", metavar="NAME", help="one of: " + ", ".join(EXPERIMENTS))
    exp.add_argument("--out", help="experiment directory (default: experiments/NAME)")
    exp.add_argument("--iterations", type=int, help="override the presets' iterations (e.g. for a quick look)")
    exp.add_argument(
        "--seeds", metavar="LIST", help="train these seeds instead of the experiment's (e.g. 0-9 or 0,3,7)"
    )
    exp.set_defaults(func=run)


def run(args) -> int:
    from norml.experiments import run_experiment

    if args.iterations is not None:
        require_positive("--iterations", args.iterations)
    seeds = tuple(parse_seeds(args.seeds)) if args.seeds else None
    result = run_experiment(args.name, args.out, args.iterations, seeds=seeds)
    print(f"experiment {result['experiment']}: runs and figures in {result['out']} (figures/report.md)")
    return 0
