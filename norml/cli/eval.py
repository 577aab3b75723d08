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
    ev.add_argument(
        "--cross-task",
        action="store_true",
        help="also the cross-task matrix (adapt on task i, act on task j) and its specificity, "
        "mean diagonal - mean off-diagonal, at the largest K of --rollouts",
    )
    ev.add_argument(
        "--bounds",
        metavar="DIR",
        action="append",
        help="with --cross-task: folders holding DR runs and oracles (runs with single_task) of the same env; "
        "adds the DR floor, the oracle ceiling and the share of the gap that adaptation closes (repeatable)",
    )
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
    if args.bounds and not args.cross_task:
        raise CliError("--bounds needs --cross-task")
    if args.cross_task:
        report["cross_task"] = cross_task(args, max(rollouts))
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(report, indent=2) + "\n")
    return 0


def cross_task(args, adapt_rollouts: int) -> dict:
    """The cross-task report (and its bounds with --bounds), printed; returned for --json."""
    from norml.evaluation import adaptation_bounds, cross_task_run, heldout_returns
    from norml.figures import FiguresError, find_runs

    report = cross_task_run(
        args.run_dir, args.checkpoint, args.tasks, adapt_rollouts, args.episodes, args.deterministic, args.seed
    )
    n = report["heldout_tasks"]
    print(f"cross-task returns (K = {adapt_rollouts}): row i adapted on held-out task i, column j acting on task j")
    print("      " + "".join(f"{'task ' + str(j):>12}" for j in range(n)))
    for i, row in enumerate(report["matrix"]):
        print(f"{'task ' + str(i):>6}" + "".join(f"{v:>12.3f}" for v in row))
    print(
        f"specificity (mean diagonal - mean off-diagonal) {report['specificity']:.3f}; "
        f"pre {report['pre_return']:.3f}, post {report['post_return']:.3f}, standing {report['standing_return']:.3f}"
        + ("" if report["offset_return"] is None else f", theta + offset {report['offset_return']:.3f}")
    )
    if not args.bounds:
        return report
    try:
        runs = [r for r in find_runs(args.bounds) if r.env == report["env"]]
    except FiguresError as exc:
        raise CliError(str(exc)) from None
    episodes = report["score_episodes"]

    def score(run):
        return heldout_returns(run.path, n, episodes, args.deterministic, args.seed)

    dr = [score(r) for r in runs if r.algo == "dr" and r.config.single_task < 0]
    oracles = [score(r) for r in runs if r.config.single_task >= 0]
    bounds = adaptation_bounds(report, dr, oracles)
    print(
        f"bounds: DR {bounds['dr_return']:.3f} ({len(dr)} run(s)), oracle {bounds['oracle_return']:.3f} "
        f"({len(oracles)} run(s)); adaptation closes {_share(bounds['gap_closed'])} of the DR-to-oracle gap"
        + ("" if bounds["offset_gap_closed"] is None else f" (offset alone {_share(bounds['offset_gap_closed'])})")
    )
    print(
        f"DR earns {_share(bounds['dr_share'])} of the oracle's return above standing: "
        + ("the family needs adaptation" if bounds["needs_adaptation"] else "one robust policy suffices")
    )
    report["bounds"] = bounds
    return report


def _share(value) -> str:
    return "n/a" if value is None else f"{100 * value:.1f} %"
