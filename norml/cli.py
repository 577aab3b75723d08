"""The `norml` command line."""

from __future__ import annotations

import argparse
import datetime
import sys
from dataclasses import fields
from pathlib import Path

from norml.algorithms import ALGORITHMS
from norml.config import ConfigError, TrainConfig, field_help, load_config_file
from norml.errors import NormlError

EXIT_USAGE = 2
EXIT_NONFINITE = 3  # training diverged: not a usage error, but a clean stop


class CliError(NormlError):
    """A user error on the command line: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not usage + traceback
        raise CliError(message)


def _experiments():
    from norml.experiments import EXPERIMENTS

    return EXPERIMENTS


def _experiment(args) -> int:
    from norml.experiments import ExperimentError, run_experiment
    from norml.figures import FiguresError
    from norml.training.checkpoint import CheckpointError
    from norml.training.train import NonFiniteError, RunDirError

    if args.iterations is not None and args.iterations < 1:
        raise CliError(f"--iterations must be >= 1, got {args.iterations}")
    try:
        seeds = tuple(parse_seeds(args.seeds)) if args.seeds else None
        result = run_experiment(args.name, args.out, args.iterations, seeds=seeds)
    except (ExperimentError, FiguresError, CheckpointError, RunDirError, ConfigError) as exc:
        raise CliError(str(exc)) from None
    except NonFiniteError as exc:
        print(f"norml: error: {exc}", file=sys.stderr)
        return EXIT_NONFINITE
    print(f"experiment {result['experiment']}: runs and figures in {result['out']} (figures/report.md)")
    return 0


def _env_names() -> tuple[str, ...]:
    from norml.envs import ENV_NAMES

    return ENV_NAMES


def _overview() -> str:
    from norml.presets import preset_names

    algos = "\n".join(f"  {a.name:<12} {a.paper_name:<18} {a.summary}" for a in ALGORITHMS.values())
    return (
        f"environments:\n  {', '.join(_env_names())}\n\nalgorithms:\n{algos}\n\n"
        f"presets (env/algo, the reference's hyperparameters):\n  {', '.join(preset_names())}"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="norml",
        description="No-Reward Meta Learning (NoRML) and MAML-RL in JAX.",
        epilog=_overview(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    train = sub.add_parser(
        "train",
        help="meta-train a policy",
        description="Meta-train ALGO on ENV from its preset; any config field can be overridden.",
        epilog=_overview()
        + "\n\nconfig fields (on the command line as --field-name VALUE, or field_name in a --config file):\n"
        + field_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("--env", help="environment: " + ", ".join(_env_names()))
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
    for f in fields(TrainConfig):
        if f.name in ("env", "algo"):
            continue
        shown = f.name in ("iterations", "seed")  # the common ones in usage; all are listed below
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest="field_" + f.name,
            metavar=f.name[0].upper() if shown else "V",
            help=f.metadata["doc"] if shown else argparse.SUPPRESS,
        )
    sub.add_parser("presets", help="list the presets and their values")

    ev = sub.add_parser(
        "eval",
        help="held-out returns before and after adaptation, with 95 %% CIs",
        description="Evaluate a run's checkpoint on its env's fixed held-out tasks.",
    )
    ev.add_argument("run_dir", metavar="DIR")
    ev.add_argument("--checkpoint", type=int, metavar="STEP", help="checkpoint iteration (default: the latest)")
    ev.add_argument("--tasks", type=int, metavar="N", help="held-out tasks (default: the run's eval_tasks)")
    ev.add_argument("--rollouts", default="1,5,25", metavar="K,K,...", help="rollouts to adapt from (default 1,5,25)")
    ev.add_argument("--steps", type=int, default=1, metavar="S", help="adaptation steps (default 1)")
    ev.add_argument("--episodes", type=int, metavar="E", help="episodes scoring each policy (default: K of training)")
    ev.add_argument("--deterministic", action="store_true", help="score policies by their mean actions")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--json", metavar="OUT", help="write the results to this JSON file")

    from norml.cli_deploy import add_parsers as add_deploy_parsers  # adapt, rollout

    add_deploy_parsers(sub)
    exp = sub.add_parser(
        "experiment",
        help="run everything one paper figure needs, then draw it (resumable)",
        description="Experiments: " + "; ".join(f"{e.name} = {e.figure}" for e in _experiments().values()),
    )
    exp.add_argument("name", metavar="NAME", help="one of: " + ", ".join(_experiments()))
    exp.add_argument("--out", help="experiment directory (default: experiments/NAME)")
    exp.add_argument("--iterations", type=int, help="override the presets' iterations (e.g. for a quick look)")
    exp.add_argument(
        "--seeds", metavar="LIST", help="train these seeds instead of the experiment's (e.g. 0-9 or 0,3,7)"
    )

    from norml.cli_figures import add_parsers as add_figures_parsers  # figures

    add_figures_parsers(sub)
    from norml.sweep import add_parser as add_sweep_parser  # sweep (Optuna imported only when run)

    add_sweep_parser(sub)
    return parser


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,3,7' -> [0, 3, 7]; '1-2,5' -> [1, 2, 5]."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                seeds.extend(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise CliError(f"--seeds must look like 0-4 or 0,3,7, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise CliError(f"--seeds must name distinct seeds >= 0, got {text!r}")
    return seeds


def _resolve_resume(args, file_fields, overrides):
    """The config and the seeds of the run being resumed (one run dir, or seed_<s>/ dirs)."""
    from norml.config import apply_overrides, validate
    from norml.training import checkpoint

    out = Path(args.resume)
    if args.out and Path(args.out) != out:
        raise CliError("--resume continues a run in its own directory; drop --out")
    if args.network or args.seeds:
        raise CliError("--network and --seeds are fixed by the run being resumed; drop them")
    seed_dirs = sorted(out.glob("seed_*"), key=lambda p: p.name)
    seeds = None
    probe = out
    if seed_dirs and not (out / checkpoint.CHECKPOINT_DIR).exists():
        try:
            seeds = sorted(int(p.name[len("seed_") :]) for p in seed_dirs)
        except ValueError:
            raise CliError(f"{str(out)!r} holds seed directories with bad names") from None
        probe = seed_dirs[0]
    try:
        meta = checkpoint.read_meta(checkpoint.latest_dir(probe))
        stored = checkpoint.config_of(meta)
    except checkpoint.CheckpointError as exc:
        raise CliError(str(exc)) from None
    for key, value in (("env", args.env), ("algo", args.algo)):
        if value is not None and value != getattr(stored, key):
            raise CliError(f"--{key} {value} does not match the run's {key} {getattr(stored, key)!r}")
    config = validate(apply_overrides(apply_overrides(stored, file_fields), overrides))
    return config, str(out), seeds, meta["iteration"]


def _train(args) -> int:
    from norml.presets import resolve_config
    from norml.training import checkpoint
    from norml.training.train import NonFiniteError, RunDirError, prepare_run_dir, seed_dir, train, train_seeds

    file_fields = load_config_file(args.config) if args.config else {}
    overrides = {
        name[len("field_") :]: value
        for name, value in vars(args).items()
        if name.startswith("field_") and value is not None
    }
    done_before = 0
    if args.resume:
        config, out, seeds, done_before = _resolve_resume(args, file_fields, overrides)
    else:
        if not args.env or not args.algo:
            raise CliError("train needs --env and --algo (or --resume DIR)")
        seeds = parse_seeds(args.seeds) if args.seeds else None
        if seeds is not None and "seed" in overrides:
            raise CliError("give either --seed or --seeds")
        config = resolve_config(args.env, args.algo, file_fields, overrides, network=args.network)
        label = f"seeds{args.seeds}" if seeds else f"seed{config.seed}"
        out = args.out or str(
            Path("runs") / f"{config.env}-{config.algo}-{label}-{datetime.datetime.now():%Y%m%d-%H%M%S}"
        )
        try:  # refuse a used or unwritable directory before any work
            for path in [seed_dir(out, s) for s in seeds] if seeds else [out]:
                prepare_run_dir(path, args.force)
        except RunDirError as exc:
            raise CliError(str(exc)) from None
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=config.iterations, desc=f"{config.env} {config.algo}", unit="it", dynamic_ncols=True)
        bar.update(done_before)

    def on_chunk(chunk):
        if bar is not None:
            runs = chunk if seeds else [chunk]
            pre = sum(r[-1]["pre_return"] for r in runs) / len(runs)
            post = sum(r[-1]["post_return"] for r in runs) / len(runs)
            bar.set_postfix(pre=f"{pre:.3f}", post=f"{post:.3f}", refresh=False)
            bar.update(len(runs[0]))

    try:
        if seeds:
            results = train_seeds(config, seeds, out, force=True, on_chunk=on_chunk, resume=bool(args.resume))
        else:
            results = [train(config, out, force=True, on_chunk=on_chunk, resume=bool(args.resume))]
    except (RunDirError, checkpoint.CheckpointError) as exc:
        raise CliError(str(exc)) from None
    except NonFiniteError as exc:
        print(f"norml: error: {exc}", file=sys.stderr)
        return EXIT_NONFINITE
    finally:
        if bar is not None:
            bar.close()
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
            f"  seed {seed}: pre_return {result.final('pre_return', window):.4f}, "
            f"post_return {result.final('post_return', window):.4f} (mean of the last {window} iterations)"
        )
    print(f"  wrote {out}: config.json, metrics.jsonl and checkpoints{' per seed_<s>/' if seeds else ''}")
    return 0


def _presets() -> int:
    from norml.presets import ENV_DEFAULTS, PRESETS

    for (env, algo), values in PRESETS.items():
        shown = ", ".join(f"{k}={v}" for k, v in {**ENV_DEFAULTS[env], **values}.items())
        print(f"{env}/{algo}: {shown}")
    return 0


def _eval(args) -> int:
    import json

    from norml.evaluation import evaluate_run
    from norml.fsutil import write_text_atomic
    from norml.training.checkpoint import CheckpointError

    try:
        rollouts = tuple(int(k) for k in args.rollouts.split(","))
    except ValueError:
        raise CliError(f"--rollouts must be a comma-separated list of integers, got {args.rollouts!r}") from None
    for name, value in (
        ("--rollouts", min(rollouts)),
        ("--steps", args.steps),
        ("--tasks", args.tasks or 1),
        ("--episodes", args.episodes or 1),
    ):
        if value < 1:
            raise CliError(f"{name} must be >= 1, got {value}")
    if args.json and Path(args.json).exists() and Path(args.json).is_dir():
        raise CliError(f"--json {args.json!r} is a directory")
    try:
        report = evaluate_run(
            args.run_dir,
            args.checkpoint,
            args.tasks,
            rollouts,
            args.steps,
            args.episodes,
            args.deterministic,
            args.seed,
        )
    except CheckpointError as exc:
        raise CliError(str(exc)) from None
    print(
        f"{report['env']} {report['algo']}, {report['checkpoint']} (iteration {report['iteration']}): "
        f"{report['heldout_tasks']} held-out tasks x {report['score_episodes']} episodes, "
        f"{report['adapt_steps']} adaptation step(s){', deterministic' if report['deterministic'] else ''}"
    )
    print(f"{'K':>5}  {'pre-adaptation return':>26}  {'post-adaptation return':>26}")
    for r in report["results"]:
        print(
            f"{r['adapt_rollouts']:>5}  {r['pre_return']:>14.3f} +- {r['pre_return_ci95']:<8.3f}  "
            f"{r['post_return']:>14.3f} +- {r['post_return_ci95']:<8.3f}"
        )
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(report, indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        from norml.compilation_cache import enable_compilation_cache

        enable_compilation_cache()  # before anything compiles; NORML_COMPILATION_CACHE=off turns it off
        if args.command == "train":
            return _train(args)
        if args.command == "presets":
            return _presets()
        if args.command == "eval":
            return _eval(args)
        if args.command == "experiment":
            return _experiment(args)
        if args.command == "sweep":
            from norml.sweep import run_sweep

            return run_sweep(args)
        if args.command in ("adapt", "rollout"):
            from norml import cli_deploy

            return cli_deploy.run_adapt(args) if args.command == "adapt" else cli_deploy.run_rollout(args)
        if args.command == "figures":
            from norml import cli_figures

            return cli_figures.run_figures(args)
        if args.command == "claims":
            from norml import cli_figures

            return cli_figures.run_claims(args)
        parser.print_help()
        return EXIT_USAGE
    except NormlError as exc:  # bad input of any kind: one line, no traceback
        print(f"norml: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("norml: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
