"""`norml sweep`: the command's arguments, handed to the Python API norml.sweep.run_study."""

from __future__ import annotations

import sys

from norml.cli.common import add_config_fields, config_overrides
from norml.sweep import (
    EXIT_NO_COMPLETE_TRIAL,
    JOURNAL_NAME,
    SAMPLERS,
    STORAGE_RETRY_SECONDS,
    check_counts,
    format_table,
    parse_range,
    run_study,
)


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="random search (or TPE) over outer lr, inner lr and initial log-std, on Optuna",
        description=(
            "Sweep the paper's three hyperparameters (outer_lr beta and inner_lr_init alpha log-uniform "
            "over value/10..value*10, log_std_init uniform over value-1.5..value+1.5, around the preset "
            "or --config file; dr keeps alpha = 0; a swept field given as a flag is held fixed). Each "
            "trial trains in DIR/trials/NNN; the objective is the final held-out post-adaptation return "
            "(maximized). Writes DIR/trials.csv and DIR/best_config.json (for norml train --config). "
            "Needs Optuna: pip install 'norml[sweep]'."
        ),
        epilog="Any config field can be given as for 'norml train' (see norml train --help), e.g. --iterations 200.",
    )
    p.add_argument("--env", required=True, help="environment")
    p.add_argument("--algo", required=True, help="algorithm")
    p.add_argument("--trials", required=True, type=int, metavar="N", help="trials in the study (the sweep stops there)")
    p.add_argument(
        "--storage",
        metavar="URL_OR_PATH",
        help=f"journal file path, or a database URL (postgresql://..., sqlite:///...) shared by "
        f"workers on many machines (default: DIR/{JOURNAL_NAME})",
    )
    p.add_argument(
        "--storage-retry",
        type=float,
        default=STORAGE_RETRY_SECONDS,
        metavar="SECONDS",
        help="how long the workers retry a database server that is down or restarting before giving up "
        f"(default {STORAGE_RETRY_SECONDS:.0f})",
    )
    p.add_argument("--workers", type=int, default=1, metavar="W", help="worker processes on this machine (default 1)")
    p.add_argument("--study", metavar="NAME", help="study name (default ENV-ALGO)")
    p.add_argument("--sampler", choices=SAMPLERS, default="random", help="random search (default, as the paper) or TPE")
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the sampler and of every trial's training (default 0)"
    )
    p.add_argument("--out", metavar="DIR", help="sweep directory (default runs/sweep-ENV-ALGO-TIME)")
    p.add_argument("--config", help="JSON or TOML file of config fields (applied after the preset)")
    p.add_argument("--network", choices=("paper", "reference"), help="network sizes over the preset (as for train)")
    p.add_argument(
        "--range",
        action="append",
        default=[],
        metavar="FIELD=LOW:HIGH",
        help="another range for a swept field, e.g. outer_lr=1e-4:1e-2 (repeatable)",
    )
    add_config_fields(p, skip=("env", "algo", "seed"), shown={"iterations": "N"})
    p.set_defaults(func=run_sweep)


def run_sweep(args) -> int:
    """Run the sweep of the parsed command line; print the trials and the best one."""
    check_counts(args.trials, args.workers, args.seed, prefix="--")  # the errors name the flags
    result = run_study(
        args.env,
        args.algo,
        trials=args.trials,
        out=args.out,
        storage=args.storage,
        study_name=args.study,
        fields=config_overrides(args),
        ranges=dict(parse_range(text) for text in args.range),
        config_file=args.config,
        network=args.network,
        workers=args.workers,
        sampler=args.sampler,
        seed=args.seed,
        storage_retry=args.storage_retry,
    )
    out, best, base = result.out, result.best, result.base
    print(format_table(list(result.rows)))
    if best is None:
        print(f"norml: error: no trial of study {result.study_name!r} completed; see {out}/trials.csv", file=sys.stderr)
        return EXIT_NO_COMPLETE_TRIAL
    print(
        f"best: trial {best['number']}, objective {best['objective']:.4f}\n"
        f"  wrote {out}/trials.csv and {out}/best_config.json "
        f"(train it: norml train --env {base.env} --algo {base.algo} --config {out}/best_config.json)"
    )
    return 0
