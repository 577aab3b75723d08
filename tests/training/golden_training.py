"""Short trainings whose metrics and parameters pin the numerics across refactors.

`python tests/training/golden_training.py OUT.json` writes them; tests/training/data/golden_training.json was
written by commit c4d2e7e (before the env registry, the perturbation transforms and the
architecture redesign of issue 11) and rewritten on another machine (tests/training/test_golden_training.py
says why), with the jax/jaxlib versions and the CPU's features recorded in it.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys

import jax
import numpy as np

CASES = (
    ("point-shaped", "norml"),
    ("point-sparse", "norml"),
    ("point-sparse", "maml"),
    ("cartpole-sensor", "norml"),
    ("cartpole-sensor", "dr"),
)
HORIZONS = {"point-shaped": 10, "point-sparse": 30, "cartpole-sensor": 60}
TIMING_KEYS = ("wall_time", "time_per_iteration", "env_steps_per_second")


def cpu_features() -> str:
    """The machine and its SIMD extensions ("x86_64: avx avx2 fma ..."): XLA's CPU code uses
    what the host has, so vector widths and fused multiply-adds, and with them the rounding of
    every reduction, follow these."""
    machine = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            flags = next(line for line in f if line.startswith(("flags", "Features"))).split(":", 1)[1].split()
    except (OSError, StopIteration):
        return f"{machine}: {platform.processor()}"
    simd = ("avx", "fma", "sse4", "f16c", "amx", "asimd", "sve", "neon")
    return f"{machine}: {' '.join(sorted(f for f in flags if f.startswith(simd)))}"


def run_case(env: str, algo: str) -> dict:
    from norml.presets import resolve_config
    from norml.training.train import train

    overrides = dict(
        iterations=3,
        num_tasks=4,
        rollouts_per_task=5,
        horizon=HORIZONS[env],
        eval_every=3,
        eval_tasks=2,
        iterations_per_call=3,
        tensorboard=False,
    )
    result = train(resolve_config(env, algo, overrides=overrides))
    leaves = jax.tree_util.tree_leaves(result.state.params)
    return {
        "metrics": [{k: v for k, v in row.items() if k not in TIMING_KEYS} for row in result.metrics],
        "params_sum": [float(np.asarray(leaf, np.float64).sum()) for leaf in leaves],
        "params_sha256": hashlib.sha256(b"".join(np.asarray(leaf).tobytes() for leaf in leaves)).hexdigest(),
    }


def main(path: str) -> None:
    import jaxlib

    out = {"versions": {"jax": jax.__version__, "jaxlib": jaxlib.__version__}, "cpu": cpu_features()}
    out["runs"] = {f"{env}/{algo}": run_case(env, algo) for env, algo in CASES}
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
