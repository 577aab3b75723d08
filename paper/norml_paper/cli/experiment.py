"""`norml experiment NAME`: run everything one paper figure needs, then draw it (see norml_paper/experiments.py)."""

from __future__ import annotations

import re

from norml.cli.common import (
    CliError,
    add_parallel_args,
    add_rollout_counts_arg,
    parse_seeds,
    require_positive,
    rollout_counts,
    start_parallel,
)


def add_parsers(sub) -> None:
    """Add the `experiment` subparser to `sub` (the `norml` subparsers)."""
    from norml_paper.experiments import EXPERIMENTS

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
    exp.add_argument(
        "--shard",
        metavar="I/N",
        help="train only the I-th of N disjoint parts of the (algorithm, seed) trainings, I 0-based "
        "(0..N-1, as $SLURM_ARRAY_TASK_ID with --array=0-(N-1)), and draw no figures; a later run "
        "without --shard on the same --out trains what is left and draws them",
    )
    add_rollout_counts_arg(exp)
    add_parallel_args(exp)
    exp.set_defaults(func=run)


def parse_shard(text: str) -> tuple[int, int]:
    """'2/4' -> (2, 4): shard I of N, 0 <= I < N; CliError otherwise."""
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not match:
        raise CliError(f"--shard must look like I/N (e.g. 0/4), got {text!r}")
    index, count = int(match[1]), int(match[2])
    if count < 1 or index >= count:
        raise CliError(f"--shard I/N needs N >= 1 and 0 <= I < N (I is 0-based), got {text!r}")
    return index, count


def run(args) -> int:
    """Run (or resume) experiment `args.name`, or one shard of it; exit code 0."""
    from norml_paper.experiments import run_experiment

    devices = start_parallel(args)
    if args.iterations is not None:
        require_positive("--iterations", args.iterations)
    seeds = tuple(parse_seeds(args.seeds)) if args.seeds else None
    shard = parse_shard(args.shard) if args.shard is not None else None
    counts = rollout_counts(args)
    result = run_experiment(
        args.name, args.out, args.iterations, seeds=seeds, shard=shard, devices=devices, rollout_counts=counts
    )
    if shard is None:
        print(f"experiment {result['experiment']}: runs and figures in {result['out']} (figures/report.md)")
        return 0
    which = f"experiment {result['experiment']} shard {shard[0]}/{shard[1]}"
    if not result["units"]:
        print(f"{which}: no trainings in this shard, nothing to do")
    else:
        print(
            f"{which}: {len(result['units'])} training(s) in {result['out']}; run without --shard to draw the figures"
        )
    return 0
