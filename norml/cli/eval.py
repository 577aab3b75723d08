"""`norml eval`: a run's held-out returns before and after adaptation, with 95 % CIs."""

from __future__ import annotations

from pathlib import Path

from norml.cli.common import CliError, parse_counts, require_positive


def add_parsers(sub) -> None:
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
    ev.set_defaults(func=run)


def run(args) -> int:
    import json

    from norml.evaluation import evaluate_run
    from norml.fsutil import write_text_atomic

    rollouts = parse_counts(args.rollouts, "--rollouts")
    for flag, value in (("--steps", args.steps), ("--tasks", args.tasks or 1), ("--episodes", args.episodes or 1)):
        require_positive(flag, value)
    if args.json and Path(args.json).exists() and Path(args.json).is_dir():
        raise CliError(f"--json {args.json!r} is a directory")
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
    print(
        f"{report['env']} {report['algo']}, {report['checkpoint']} (iteration {report['iteration']}): "
        f"{report['heldout_tasks']} held-out tasks x {report['score_episodes']} episodes, "
        f"{report['adapt_steps']} adaptation step(s){', deterministic' if report['deterministic'] else ''}"
    )
    offset = "offset_return" in report["results"][0]
    print(
        f"{'K':>5}  {'pre-adaptation return':>26}  {'post-adaptation return':>26}"
        + (f"  {'theta + offset, no step':>26}" if offset else "")
    )
    for r in report["results"]:
        print(
            f"{r['adapt_rollouts']:>5}  {r['pre_return']:>14.3f} +- {r['pre_return_ci95']:<8.3f}  "
            f"{r['post_return']:>14.3f} +- {r['post_return_ci95']:<8.3f}"
            + (f"  {r['offset_return']:>14.3f} +- {r['offset_return_ci95']:<8.3f}" if offset else "")
        )
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(report, indent=2) + "\n")
    return 0
