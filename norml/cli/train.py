"""`norml train`: meta-train ALGO on ENV from its preset, or resume a run from its latest checkpoint."""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path

from norml.algorithms import ALGORITHMS
from norml.cli.common import (
    CliError,
    add_config_fields,
    add_parallel_args,
    config_overrides,
    env_names,
    overview,
    parse_seeds,
    start_parallel,
)
from norml.config import field_help, load_config_file


def add_parsers(sub) -> None:
    train = sub.add_parser(
        "train",
        help="meta-train a policy",
        description="Meta-train ALGO on ENV from its preset; any config field can be overridden.\n\n"
        "SIGTERM or SIGINT (Ctrl-C) stops training once the running chunk ends, with a checkpoint of the\n"
        "iteration it reached, and exits 143 (SIGTERM) or 130 (SIGINT); --resume DIR then goes on exactly\n"
        "as an uninterrupted run would. A second signal stops at once. A run directory in use by another\n"
        "training (its .lock held) is refused, as is a checkpoint that cannot be written (a full disk):\n"
        "exit 2, the previous checkpoint current.",
        epilog=overview()
        + "\n\nconfig fields (on the command line as --field-name VALUE, or field_name in a --config file):\n"
        + field_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("--env", help="environment: " + ", ".join(env_names()))
    train.add_argument("--algo", help="algorithm: " + ", ".join(ALGORITHMS))
    train.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its latest checkpoint")
    train.add_argument(
        "--seeds", metavar="LIST", help="several seeds in one compiled run, e.g. 0-4 or 0,3,7 (writes DIR/seed_<s>/)"
    )
    train.add_argument(
        "--network",
        choices=("paper", "reference"),
        help="network sizes over the preset: the paper's (2x50 tanh policy, 2x50 ReLU A_psi) or the reference code's",
    )
    train.add_argument("--out", help="run directory (default: runs/ENV-ALGO-seedS-TIME)")
    train.add_argument("--config", help="JSON or TOML file of config fields (applied after the preset)")
    train.add_argument("--force", action="store_true", help="reuse an output directory that holds a run")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    group = train.add_argument_group("config fields (override the preset)")
    # the common ones in usage; all are listed in the epilog
    add_config_fields(group, skip=("env", "algo"), shown={"iterations": "I", "seed": "S"})
    add_parallel_args(train)
    train.set_defaults(func=run)


def _resolve_resume(args, file_fields, overrides):
    """The run being resumed (a RunDir: one run dir, or seed_<s>/ dirs), its config and its iteration."""
    from norml import run_dir
    from norml.config import apply_overrides, validate
    from norml.training import checkpoint

    out = Path(args.resume)
    if args.out and Path(args.out) != out:
        raise CliError("--resume continues a run in its own directory; drop --out")
    if args.network or args.seeds:
        raise CliError("--network and --seeds are fixed by the run being resumed; drop them")
    run = run_dir.RunDir.existing(out)
    meta = checkpoint.read_meta(run_dir.checkpoint_dir(run.dirs[0]))
    stored = checkpoint.config_of(meta)
    for key, value in (("env", args.env), ("algo", args.algo)):
        if value is not None and value != getattr(stored, key):
            raise CliError(f"--{key} {value} does not match the run's {key} {getattr(stored, key)!r}")
    config = validate(apply_overrides(apply_overrides(stored, file_fields), overrides))
    return run, config, meta["iteration"]


def run(args) -> int:
    devices = start_parallel(args)  # first: a multi-process run is joined before any JAX work

    from norml import parallel
    from norml.presets import resolve_config
    from norml.run_dir import RunDir
    from norml.training.train import train

    file_fields = load_config_file(args.config) if args.config else {}
    overrides = config_overrides(args)
    done_before = 0
    if args.resume:
        run_dir, config, done_before = _resolve_resume(args, file_fields, overrides)
    else:
        if not args.env or not args.algo:
            raise CliError("train needs --env and --algo (or --resume DIR)")
        seeds = parse_seeds(args.seeds) if args.seeds else None
        if seeds is not None and "seed" in overrides:
            raise CliError("give either --seed or --seeds")
        config = resolve_config(args.env, args.algo, file_fields, overrides, network=args.network)
        label = f"seeds{args.seeds}" if seeds else f"seed{config.seed}"
        out = args.out or str(
            # MODULE:NAME -> NAME: a folder name without a colon
            Path("runs")
            / f"{config.env.rpartition(':')[2]}-{config.algo}-{label}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
        )
        run_dir = RunDir(out, seeds, force=args.force)
    seeds = run_dir.seeds
    configs = [config.replace(seed=s) for s in seeds] if seeds else [config]
    bar = None
    if not args.quiet and parallel.is_writer():
        from tqdm import tqdm

        bar = tqdm(total=config.iterations, desc=f"{config.env} {config.algo}", unit="it", dynamic_ncols=True)
        bar.update(done_before)
        bar.set_postfix_str("compiling the training program (seconds to minutes, once)", refresh=True)

    def on_chunk(runs):
        if bar is not None:
            pre = sum(r[-1]["pre_return"] for r in runs) / len(runs)
            post = sum(r[-1]["post_return"] for r in runs) / len(runs)
            bar.set_postfix(pre=f"{pre:.3f}", post=f"{post:.3f}", refresh=False)
            bar.update(len(runs[0]))

    try:  # a RunDirError, CheckpointError or NonFiniteError goes on to main, once the bar is closed
        results = train(configs, run_dir, on_chunk=on_chunk, devices=devices)
    finally:
        if bar is not None:
            bar.close()
    if not parallel.is_writer():
        return 0  # process 0 reports
    first = results[0]
    steps = sum(r.metrics[-1]["env_steps"] for r in results)
    print(
        f"done: {config.algo} on {config.env}, {len(first.metrics)} iterations x {len(results)} seed(s) in "
        f"{first.wall_seconds:.1f} s (first call incl. compile {first.compile_seconds:.1f} s), {steps:,} env steps "
        f"({steps / max(first.wall_seconds, 1e-9):,.0f}/s)"
    )
    for seed, result in zip(seeds or [config.seed], results, strict=True):
        window = min(50, len(result.metrics))
        print(
            f"  seed {seed}: {_held_out(result.metrics)}training pre_return {result.final('pre_return', window):.4f}, "
            f"post_return {result.final('post_return', window):.4f} (mean of the last {window} iterations)"
        )
    print(f"  wrote {run_dir.path}: config.json, metrics.jsonl and checkpoints{' per seed_<s>/' if seeds else ''}")
    return 0


def _held_out(metrics: list[dict]) -> str:
    """'held-out pre X, post Y +- H (iteration I); ' from the last evaluated row, '' if none."""
    for row in reversed(metrics):
        if isinstance(row.get("eval_post_return"), (int, float)):
            return (
                f"held-out pre {row['eval_pre_return']:.4f}, post {row['eval_post_return']:.4f} "
                f"+- {row.get('eval_post_return_ci95', float('nan')):.4f} (iteration {row['iteration']}); "
            )
    return ""
