"""Run by tests/test_sharding.py in a fresh interpreter: trainings on 1 device and sharded over 2.

XLA's host device count is fixed when JAX starts, so the test runs this script with
XLA_FLAGS=--xla_force_host_platform_device_count=2 (and JAX_ENABLE_X64 for float64). Usage:

    python tests/sharding_check.py CASE [CASE ...]   (CASE: point, minibatches, seeds, cheetah)

Prints one JSON line: {case: {"devices_1": [...], "devices_2": [...], "param_diff": float}},
each list the per-seed metrics rows, so the test compares them against each other.
"""

from __future__ import annotations

import json
import sys

import jax
import numpy as np

from norml.presets import resolve_config
from norml.training.train import train

SMALL = {
    "num_tasks": 4,
    "rollouts_per_task": 2,
    "horizon": 5,
    "iterations": 2,
    "iterations_per_call": 2,
    "eval_every": 2,
    "eval_tasks": 4,
}

CASES = {  # (env, algo, extra fields, seeds)
    "point": ("point-shaped", "norml", {}, [0]),
    # the PPO update's masked minibatches; the sharded evaluation is the other cases' (2 programs fewer);
    # with the pre-update sampling term, whose task statistics span the shards, here and in "seeds"
    "minibatches": (
        "point-shaped",
        "maml",
        {"ppo_epochs": 2, "ppo_minibatches": 2, "eval_every": 0, "presampling_weight": 0.5},
        [0],
    ),
    "seeds": ("point-shaped", "norml", {"presampling_weight": 0.5}, [0, 1]),
    "cheetah": ("halfcheetah-motor", "norml", {"horizon": 10}, [0]),  # mujoco-batch: a pure_callback per shard
}


def run(case: str) -> dict:
    env, algo, extra, seeds = CASES[case]
    config = resolve_config(env, algo, overrides={**SMALL, **extra})
    results = {d: train([config.replace(seed=s) for s in seeds], devices=d) for d in (1, 2)}
    diffs = [
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for r1, r2 in zip(results[1], results[2], strict=True)
        for a, b in zip(
            jax.tree_util.tree_leaves(r1.state.params), jax.tree_util.tree_leaves(r2.state.params), strict=True
        )
    ]
    return {
        "devices_1": [r.metrics for r in results[1]],
        "devices_2": [r.metrics for r in results[2]],
        "param_diff": max(diffs),
        "device_count": jax.device_count(),
    }


if __name__ == "__main__":
    print(json.dumps({case: run(case) for case in sys.argv[1:]}))
