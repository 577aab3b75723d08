"""Per-task held-out returns of runs' latest checkpoints, from a fresh evaluation draw.

usage: python scripts/heldout_per_task.py RUN_DIR [RUN_DIR ...] [--key K]

For each run: the mean post-adaptation return over the held-out tasks x episodes (the training
evaluator's protocol: K = rollouts_per_task rollouts to adapt and to score, stochastic actions)
with evaluation key K instead of training's own, the median task, the three worst tasks (task
angle in degrees, mean return), the fraction of episodes that needed more than two steps and
the fraction that never reached the goal (point-sparse: return -100). It shows how much a
seed's final `eval_post_return` moves between evaluation draws alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from norml import run_dir
from norml.evaluation import heldout_program
from norml.learner import MetaLearner
from norml.training import checkpoint


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--key", type=int, default=0, help="evaluation key (training's evaluations use their own)")
    args = parser.parse_args(argv)
    for run in args.runs:
        state, config = checkpoint.load(run_dir.checkpoint_dir(run))
        learner = MetaLearner.from_config(config)
        tasks = learner.env.heldout_tasks(config.eval_tasks)
        # a raw key, outside norml.evaluation's heldout_key rule: a draw that no evaluation of
        # norml's makes (results/diagnostics/point-sparse-norml-heldout-redraw.txt used key 0)
        post = np.asarray(
            jax.device_get(heldout_program(learner)(state.params, state.hyperparams, jax.random.key(args.key)))[
                "post_returns"
            ]
        )
        per_task = post.mean(axis=1)
        angles = np.degrees(np.asarray(getattr(tasks, "rotation", np.zeros(len(per_task)))))
        worst = [(round(float(angles[i])), round(float(per_task[i]), 1)) for i in np.argsort(per_task)[:3]]
        print(
            f"{run.name}: mean {post.mean():.2f}, median task {np.median(per_task):.2f}, worst tasks {worst}, "
            f"episodes > 2 steps {np.mean(post < -2):.3f}, never reached {np.mean(post <= -100):.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
