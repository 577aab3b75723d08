"""A small Optuna sweep over NoRML's two learning rates on the glider family, from Python.

    python -m examples.sweep [--quick] [--out DIR] [--trials N]    # from the repo root

norml.sweep has no Python function taking plain arguments (`run_sweep` takes the parsed
command line), so this drives `norml sweep` in-process through `norml.cli.main`: the same
study, storage (DIR/study.journal) and outputs (DIR/trials.csv, DIR/best_config.json, one run
directory per trial under DIR/trials/). Needs Optuna: pip install 'norml[sweep]'.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from norml.cli import main as norml_cli

ENV = "examples.custom_env:glider-flipped"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 trials of 3 iterations: a smoke test")
    parser.add_argument("--out", default="runs/sweep-glider-flipped", help="sweep directory (re-running resumes it)")
    parser.add_argument("--trials", type=int, default=8)
    args = parser.parse_args(argv)

    # each trial trains the env's default budget (300 iterations, ~16 s here); --quick: 3
    quick = ["--trials", "2", "--iterations", "3"] if args.quick else ["--trials", str(args.trials)]
    code = norml_cli(
        ["sweep", "--env", ENV, "--algo", "norml", "--out", args.out, "--seed", "100", *quick]
        # sweep alpha and beta around the env's defaults (1.0, 3e-3); hold the initial log-std fixed
        + ["--range", "inner_lr_init=0.3:3", "--range", "outer_lr=1e-3:1e-2", "--log-std-init", "-0.5"]
    )
    if code != 0:
        return code

    out = Path(args.out)
    with open(out / "trials.csv", newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["objective"]]
    best = json.loads((out / "best_config.json").read_text())
    alpha, beta = best["inner_lr_init"], best["outer_lr"]
    print(f"{len(rows)} complete trials; best: inner_lr_init {alpha:.3g}, outer_lr {beta:.3g}")
    print(f"train it: norml train --env {ENV} --algo norml --config {out / 'best_config.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
