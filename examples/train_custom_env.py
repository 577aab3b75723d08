"""Meta-train NoRML on the custom glider family (examples/custom_env.py) from Python.

    python -m examples.train_custom_env [--quick] [--out DIR] [--seed S]    # from the repo root

The env is named `MODULE:NAME`, so the run directory re-imports `examples.custom_env` whenever
it is loaded again (`norml eval DIR`, `norml.load(DIR)`), from the repo root, with no edit to norml.
"""

from __future__ import annotations

import argparse

import norml

ENV = "examples.custom_env:glider-flipped"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 iterations: a smoke test, not a result")
    parser.add_argument("--out", default="runs/glider-flipped-norml", help="run directory (replaced if it exists)")
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args(argv)

    # The hyperparameters (and 300 iterations) are the env's registered defaults; anything given
    # here as a keyword overrides them, e.g. norml.train(ENV, "norml", iterations=600).
    quick = {"iterations": 3} if args.quick else {}
    result = norml.train(ENV, "norml", out=args.out, seed=args.seed, force=True, **quick)

    # held-out rows: every eval_every iterations and at the end
    for row in result.metrics:
        if "eval_post_return" in row:
            print(
                f"iteration {row['iteration']:>4}: held-out return before adaptation "
                f"{row['eval_pre_return']:7.2f} +- {row['eval_pre_return_ci95']:.2f}, "
                f"after {row['eval_post_return']:7.2f} +- {row['eval_post_return_ci95']:.2f}"
            )
    print(f"run directory: {result.out_dir} ({result.wall_seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
