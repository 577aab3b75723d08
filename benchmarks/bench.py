"""Training throughput beside the bare rollouts of the same batch, measured in one run.

    python benchmarks/bench.py                       # point envs, all algorithms
    python benchmarks/bench.py --envs point-shaped --algos norml --whole-process

For each (env, algo): compile seconds of the training program, seconds per meta-iteration,
training env-steps/s (every simulated step of D_train and D_test, M x K x H x 2 per iteration,
counted whether or not an episode had already ended), and the env-steps/s of the bare jitted
rollouts of the same M x K x H batch by the meta-policy. The ratio of the two is the figure to
read: absolute numbers drift by 20-40 % between runs on shared machines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import jax

from norml.algorithms import ALGORITHM_NAMES
from norml.learner import MetaLearner
from norml.presets import resolve_config
from norml.training.train import make_chunk_runner


def _best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def measure(env: str, algo: str, iterations: int, repeats: int) -> dict:
    config = resolve_config(env, algo, overrides={"iterations_per_call": iterations})
    learner = MetaLearner.from_config(config)
    state = jax.jit(learner.init)(jax.random.key(0))
    runner = make_chunk_runner(learner, state)
    start = time.perf_counter()
    compiled = runner.lower(state, iterations).compile()
    compile_seconds = time.perf_counter() - start
    jax.block_until_ready(compiled(state, iterations))  # warm-up
    per_iteration = _best_of(lambda: compiled(state, iterations), repeats) / iterations

    tasks = learner.env.sample_tasks(jax.random.key(1), config.num_tasks)
    rollout = jax.jit(lambda key: learner.sample(state.params["policy"], tasks, key, per_task_params=False))
    jax.block_until_ready(rollout(jax.random.key(2)))
    rollout_seconds = _best_of(lambda: rollout(jax.random.key(3)), repeats * 3)

    batch_steps = config.num_tasks * config.rollouts_per_task * config.horizon
    train_rate = 2 * batch_steps / per_iteration
    rollout_rate = batch_steps / rollout_seconds
    return {
        "env": env,
        "algo": algo,
        "batch": f"{config.num_tasks}x{config.rollouts_per_task}x{config.horizon}",
        "compile_s": round(compile_seconds, 2),
        "s_per_iteration": round(per_iteration, 5),
        "train_steps_per_s": round(train_rate),
        "rollout_steps_per_s": round(rollout_rate),
        "ratio": round(train_rate / rollout_rate, 3),
    }


def whole_process(env: str, algo: str, iterations: int) -> float:
    """Wall-clock seconds of `norml train` in a fresh process: import, compile, run, write."""
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "norml", "train", "--env", env, "--algo", algo, "--iterations", str(iterations),
               "--out", out, "--quiet", "--force"]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="point-shaped,point-sparse")
    parser.add_argument("--algos", default=",".join(ALGORITHM_NAMES))
    parser.add_argument("--iterations", type=int, default=20, help="iterations per timed call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--whole-process", action="store_true", help="also time 1000 iterations of `norml train`")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()

    print(f"# {platform.node()} {os.cpu_count()} cpus, jax {jax.__version__} on {jax.default_backend()}")
    header = ["env", "algo", "batch", "compile_s", "s_per_iteration", "train_steps_per_s", "rollout_steps_per_s", "ratio"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    rows = []
    for env in args.envs.split(","):
        for algo in args.algos.split(","):
            iterations = args.iterations
            row = measure(env, algo, iterations, args.repeats)
            rows.append(row)
            print("| " + " | ".join(str(row[k]) for k in header) + " |", flush=True)
    if args.whole_process:
        for env in args.envs.split(","):
            for algo in args.algos.split(","):
                seconds = whole_process(env, algo, 1000)
                rows.append({"env": env, "algo": algo, "whole_process_1000_iterations_s": round(seconds, 2)})
                print(f"whole process, 1000 iterations of {env} {algo}: {seconds:.1f} s", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
