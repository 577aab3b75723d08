"""A small Optuna sweep over NoRML's two learning rates on the glider family, from Python.

    python -m examples.sweep [--quick] [--out DIR] [--trials N]    # from the repo root

`norml.sweep.run_study` is the Python form of `norml sweep`: the same study, storage
(DIR/study.journal) and outputs (DIR/trials.csv, DIR/best_config.json, one run directory per
trial under DIR/trials/); it returns the best trial's config and objective. Needs Optuna:
pip install 'norml[sweep]'.
"""

from __future__ import annotations

import argparse
import sys

from norml.sweep import SweepError, format_table, run_study

ENV = "examples.custom_env:glider-flipped"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 trials of 3 iterations: a smoke test")
    parser.add_argument("--out", default="runs/sweep-glider-flipped", help="sweep directory (re-running resumes it)")
    parser.add_argument("--trials", type=int, default=8)
    args = parser.parse_args(argv)

    # each trial trains the env's default budget (300 iterations, ~16 s here); --quick: 3.
    # Sweep alpha and beta around the env's defaults (1.0, 3e-3); hold the initial log-std fixed.
    fields = {"log_std_init": -0.5, **({"iterations": 3} if args.quick else {})}
    try:
        result = run_study(
            ENV,
            "norml",
            trials=2 if args.quick else args.trials,
            out=args.out,
            seed=100,
            fields=fields,
            ranges={"inner_lr_init": (0.3, 3.0), "outer_lr": (1e-3, 1e-2)},
        )
    except SweepError as exc:  # Optuna missing, bad arguments, a storage that cannot open
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(list(result.rows)))
    if result.best_config is None:
        print(f"error: no trial completed; see {result.out / 'trials.csv'}", file=sys.stderr)
        return 1

    complete = sum(row["objective"] is not None for row in result.rows)
    alpha, beta = result.best_config.inner_lr_init, result.best_config.outer_lr
    print(f"best: trial {result.best['number']}, objective {result.objective:.4f}")
    print(f"{complete} complete trials; best: inner_lr_init {alpha:.3g}, outer_lr {beta:.3g}")
    print(f"train it: norml train --env {ENV} --algo norml --config {result.out / 'best_config.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
