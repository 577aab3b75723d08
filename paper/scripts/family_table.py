"""Held-out returns of the MuJoCo-family experiments: meta-policy, theta + offset, adapted.

usage: python paper/scripts/family_table.py results/ [--families hopper-swap,...] [--json OUT]

For each `results/FAMILY/ALGO/seed_<s>/` with a final checkpoint, `norml eval`'s evaluation
(norml.evaluation.evaluate_run) on the family's held-out tasks, adapting from K =
rollouts_per_task rollouts of the meta-policy and scoring each policy over as many episodes:
the meta-policy (pre), theta + offset without the inner step (offset only, algorithms with
an offset) and the adapted policy (post). Prints one markdown row per seed (the means over the
held-out tasks x episodes, the training's iterations and wall-clock) and, per family, the mean
over seeds of post - pre and post - offset with each seed's value. `--json` writes the rows.

For an offset it also compares the offset with the meta-policy's own displacement from its
initial parameters, theta - theta_0: the cosine and the norm ratio. The offset's outer
gradient is theta's without the second-order path through the inner step, and Adam's steps do
not depend on a gradient's scale, so where alpha * (that path) is small the two move alike:
offset ~ theta - theta_0, and theta + offset ~ theta_0 + 2 (theta - theta_0).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import jax
import jax.flatten_util
import jax.numpy as jnp

from norml import run_dir
from norml.evaluation import evaluate_run
from norml.learner import Hyperparams, MetaLearner
from norml.presets import LOCOMOTION_FAMILIES
from norml.training import checkpoint
from norml.training.programs import init_states


def offset_against_drift(run: Path) -> tuple[float, float] | None:
    """(cosine, norm ratio) of the final offset against theta - theta_0, or None without an offset."""
    state, config = checkpoint.load(run_dir.checkpoint_dir(run))
    if "offset" not in state.params:
        return None
    start = init_states(MetaLearner.from_config(config), Hyperparams.from_config(config), [config.seed])
    theta_0 = jax.tree_util.tree_map(lambda a: a[0], start.params["policy"])
    drift = jax.flatten_util.ravel_pytree(jax.tree_util.tree_map(jnp.subtract, state.params["policy"], theta_0))[0]
    offset = jax.flatten_util.ravel_pytree(state.params["offset"])[0]
    norms = jnp.linalg.norm(offset) * jnp.linalg.norm(drift)
    return float(offset @ drift / norms), float(jnp.linalg.norm(offset) / jnp.linalg.norm(drift))


def seed_row(run: Path) -> dict:
    config = json.loads((run / "config.json").read_text())["config"]
    k = config["rollouts_per_task"]
    report = evaluate_run(run, adapt_rollouts=(k,), score_episodes=k)
    (result,) = report["results"]
    last = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    drift = offset_against_drift(run)
    return {
        "family": config["env"],
        "algo": config["algo"],
        "seed": config["seed"],
        "iteration": report["iteration"],
        "wall_time_s": last["wall_time"],
        "heldout_tasks": report["heldout_tasks"],
        "episodes": report["score_episodes"],
        "pre": result["pre_return"],
        "offset_only": result.get("offset_return"),
        "post": result["post_return"],
        "offset_drift_cosine": None if drift is None else drift[0],
        "offset_drift_ratio": None if drift is None else drift[1],
    }


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--families", default=",".join(LOCOMOTION_FAMILIES))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    rows = []
    for family in args.families.split(","):
        for run in sorted((args.results / family).glob("*/seed_*")):
            if run_dir.has_checkpoint(run):
                rows.append(seed_row(run))
    print(
        "| family | algo | seed | iterations | wall-clock | pre | theta + offset | post | offset vs theta - theta_0 |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        drift = (
            "-"
            if r["offset_drift_cosine"] is None
            else (f"cos {r['offset_drift_cosine']:.3f}, x{r['offset_drift_ratio']:.2f}")
        )
        print(
            f"| {r['family']} | {r['algo']} | {r['seed']} | {r['iteration']} | {r['wall_time_s'] / 60:.1f} min "
            f"| {_fmt(r['pre'])} | {_fmt(r['offset_only'])} | {_fmt(r['post'])} | {drift} |"
        )
    print()
    for family in dict.fromkeys(r["family"] for r in rows):
        for algo in dict.fromkeys(r["algo"] for r in rows if r["family"] == family):
            group = [r for r in rows if r["family"] == family and r["algo"] == algo]
            gains = [r["post"] - r["pre"] for r in group]
            line = f"- {family} {algo}, {len(group)} seeds: post - pre {statistics.fmean(gains):+.1f} ("
            line += " / ".join(f"{g:+.1f}" for g in gains) + ")"
            if all(r["offset_only"] is not None for r in group):
                steps = [r["post"] - r["offset_only"] for r in group]
                line += f", post - offset only {statistics.fmean(steps):+.1f} ("
                line += " / ".join(f"{g:+.1f}" for g in steps) + ")"
            print(line)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
