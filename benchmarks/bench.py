"""Training throughput beside the bare rollouts of the same batch, measured in one run.

    python benchmarks/bench.py                       # point envs, all algorithms
    python benchmarks/bench.py --envs point-shaped --algos norml --whole-process
    python benchmarks/bench.py --envs point-shaped --algos norml --sweep-trials 5

For each (env, algo): compile seconds of the training program, seconds per meta-iteration,
training env-steps/s (every simulated slot of D_train and D_test, M x K x H x 2 per iteration,
whether or not its episode had already ended; and the real transitions alone), and the
env-steps/s of the bare jitted rollouts of the same M x K x H batch by the meta-policy. For the
half cheetah, also `mujoco.batch.Batch` alone on the same number of environments, and the
ratio is training's real transitions/s over it. Ratios are the figures to read: absolute
numbers drift by 20-40 % between runs on shared machines.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import time

import jax

from norml.algorithms import ALGORITHM_NAMES
from norml.learner import Hyperparams, MetaLearner
from norml.presets import resolve_config
from norml.training.programs import init_states, make_chunk_runner


def _best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def measure(env: str, algo: str, iterations: int, repeats: int, overrides: dict | None = None) -> dict:
    config = resolve_config(env, algo, overrides={"iterations_per_call": iterations, **(overrides or {})})
    learner = MetaLearner.from_config(config)
    state = init_states(learner, Hyperparams.from_config(config), [0])  # one run: a leading runs axis of one
    runner = make_chunk_runner(learner, state)
    start = time.perf_counter()
    compiled = runner.lower(state, iterations).compile()
    compile_seconds = time.perf_counter() - start
    _, metrics = jax.block_until_ready(compiled(state, iterations))  # warm-up
    per_iteration = _best_of(lambda: compiled(state, iterations), repeats) / iterations
    valid_steps = float(metrics["env_steps"][:, :iterations].sum()) / iterations  # [runs, chunk]

    tasks = learner.env.sample_tasks(jax.random.key(1), config.num_tasks)
    theta = jax.tree_util.tree_map(lambda x: x[0], state.params["policy"])
    rollout = jax.jit(lambda key: learner.sample(theta, tasks, key, per_task_params=False))
    jax.block_until_ready(rollout(jax.random.key(2)))
    rollout_seconds = _best_of(lambda: rollout(jax.random.key(3)), max(1, repeats))

    batch_steps = config.num_tasks * config.rollouts_per_task * config.horizon
    row = {
        "env": env,
        "algo": algo,
        "batch": f"{config.num_tasks}x{config.rollouts_per_task}x{config.horizon}",
        "compile_s": round(compile_seconds, 2),
        "s_per_iteration": round(per_iteration, 5),
        # every simulated slot of D_train and D_test (M x K x H x 2), and the real transitions
        "train_steps_per_s": round(2 * batch_steps / per_iteration),
        "train_valid_steps_per_s": round(valid_steps / per_iteration),
        "rollout_steps_per_s": round(batch_steps / rollout_seconds),
    }
    row["ratio"] = round(row["train_steps_per_s"] / row["rollout_steps_per_s"], 3)
    if env == "halfcheetah-motor":
        from norml.envs.halfcheetah import raw_batch_throughput

        # the simulator alone at the policy's action noise (the gait sets the contact cost)
        raw = raw_batch_throughput(
            config.num_tasks * config.rollouts_per_task,
            300,
            int(config.env_options.get("sim_threads", 0)),
            control_std=float(jax.numpy.exp(config.log_std_init)),
        )
        row["raw_mujoco_batch_steps_per_s"] = round(raw)
        row["ratio"] = round(row["train_valid_steps_per_s"] / raw, 3)
    return row


def seeds_speedup(env: str, algo: str, num_seeds: int, iterations: int, repeats: int) -> dict:
    """Seconds per iteration of `num_seeds` vmapped seeds beside one seed, in the same run."""
    config = resolve_config(env, algo, overrides={"iterations_per_call": iterations})
    learner = MetaLearner.from_config(config)
    hyper = Hyperparams.from_config(config)
    single = init_states(learner, hyper, [0])
    stacked = init_states(learner, hyper, list(range(num_seeds)))
    times = {}
    for name, state in (("single", single), ("vmapped", stacked)):
        compiled = make_chunk_runner(learner, state).lower(state, iterations).compile()
        jax.block_until_ready(compiled(state, iterations))
        times[name] = _best_of(functools.partial(compiled, state, iterations), repeats) / iterations
    return {
        "env": env,
        "algo": algo,
        "seeds": num_seeds,
        "s_per_iteration_one_seed": round(times["single"], 5),
        "s_per_iteration_all_seeds_vmapped": round(times["vmapped"], 5),
        "speedup_over_sequential": round(num_seeds * times["single"] / times["vmapped"], 2),
    }


def whole_process(env: str, algo: str, iterations: int, cache: str | None = None) -> float:
    """Wall-clock seconds of `norml train` in a fresh process: import, compile, run, write.

    `cache`: the compilation cache directory (NORML_CACHE_DIR); None turns the cache off.
    """
    import tempfile

    environment = {**os.environ, "NORML_COMPILATION_CACHE": "on" if cache else "off"}
    if cache:
        environment["NORML_CACHE_DIR"] = cache
    with tempfile.TemporaryDirectory() as out:
        cmd = [
            sys.executable,
            "-m",
            "norml",
            "train",
            "--env",
            env,
            "--algo",
            algo,
            "--iterations",
            str(iterations),
            "--out",
            out,
            "--quiet",
            "--force",
        ]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=environment)
        return time.perf_counter() - start


def sweep_trials(env: str, algo: str, trials: int, iterations: int) -> dict:
    """Seconds per trial of `trials` trainings in one process whose configs differ only in the
    swept hyperparameters (as a sweep worker's do): sharing the compiled programs, and compiling
    each trial afresh (programs.clear_programs() before each: every trial's cost before
    hyperparameters were traced inputs). The persistent compilation cache stays off."""
    from norml.training import programs
    from norml.training.train import train

    base = resolve_config(env, algo, overrides={"iterations": iterations, "tensorboard": False})
    factors = [2.0 ** (i % 3 - 1) for i in range(trials)]  # 1/2, 1, 2, 1/2, ... of each value

    def configs():
        for i, f in enumerate(factors):
            yield base.replace(
                outer_lr=base.outer_lr * f,
                inner_lr_init=base.inner_lr_init * f,
                log_std_init=base.log_std_init - 0.1 * i,
            )

    seconds = {}
    for mode in ("per_trial_compile", "shared"):
        programs.clear_programs()
        times = []
        for config in configs():
            if mode == "per_trial_compile":
                programs.clear_programs()
            start = time.perf_counter()
            train(config)
            times.append(time.perf_counter() - start)
        seconds[mode] = times
    later = {mode: sum(t[1:]) / (trials - 1) for mode, t in seconds.items()}
    return {
        "env": env,
        "algo": algo,
        "sweep_trials": trials,
        "iterations_per_trial": iterations,
        "first_trial_s": round(seconds["shared"][0], 2),
        "later_trial_s_per_trial_compile": round(later["per_trial_compile"], 2),
        "later_trial_s_shared": round(later["shared"], 2),
        "speedup": round(later["per_trial_compile"] / later["shared"], 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="point-shaped,point-sparse")
    parser.add_argument("--algos", default=",".join(ALGORITHM_NAMES))
    parser.add_argument("--iterations", type=int, default=20, help="iterations per timed call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--whole-process",
        action="store_true",
        help="also time 1000 iterations of `norml train`, cold and with a warm compilation cache",
    )
    parser.add_argument("--seeds-speedup", type=int, metavar="S", help="also time S vmapped seeds against one seed")
    parser.add_argument(
        "--sweep-trials",
        type=int,
        metavar="N",
        help="also time N in-process trials of a sweep, shared vs compiled each",
    )
    parser.add_argument("--sweep-iterations", type=int, default=50, help="iterations per sweep trial")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()

    print(f"# {platform.node()} {os.cpu_count()} cpus, jax {jax.__version__} on {jax.default_backend()}")
    header = [
        "env",
        "algo",
        "batch",
        "compile_s",
        "s_per_iteration",
        "train_steps_per_s",
        "train_valid_steps_per_s",
        "rollout_steps_per_s",
        "raw_mujoco_batch_steps_per_s",
        "ratio",
    ]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    rows = []
    for env in args.envs.split(","):
        for algo in args.algos.split(","):
            if env == "halfcheetah-motor":
                # 400k env steps per iteration; a near-zero initial mean keeps every episode
                # alive for all 1000 steps, so each simulated slot is a real transition
                row = measure(env, algo, 1, 1, {"init_std": 1e-3})
            else:
                row = measure(env, algo, args.iterations, args.repeats)
            rows.append(row)
            print("| " + " | ".join(str(row.get(k, "")) for k in header) + " |", flush=True)
    if args.seeds_speedup:
        for env in args.envs.split(","):
            for algo in args.algos.split(","):
                row = seeds_speedup(env, algo, args.seeds_speedup, args.iterations, args.repeats)
                rows.append(row)
                print(
                    f"{args.seeds_speedup} seeds vmapped, {env} {algo}: "
                    f"{row['s_per_iteration_all_seeds_vmapped']} s/iteration against "
                    f"{row['s_per_iteration_one_seed']} for one seed: "
                    f"{row['speedup_over_sequential']}x over sequential",
                    flush=True,
                )
    if args.whole_process:
        for env in args.envs.split(","):
            for algo in args.algos.split(","):
                import tempfile

                with tempfile.TemporaryDirectory() as cache:  # empty: the first run compiles, the second loads
                    cold = whole_process(env, algo, 1000, cache)
                    warm = whole_process(env, algo, 1000, cache)
                rows.append(
                    {
                        "env": env,
                        "algo": algo,
                        "whole_process_1000_iterations_cold_s": round(cold, 2),
                        "whole_process_1000_iterations_warm_s": round(warm, 2),
                    }
                )
                print(
                    f"whole process, 1000 iterations of {env} {algo}: cold {cold:.1f} s, warm {warm:.1f} s "
                    f"(compilation cache; {cold / warm:.2f}x)",
                    flush=True,
                )
    if args.sweep_trials:
        for env in args.envs.split(","):
            for algo in args.algos.split(","):
                row = sweep_trials(env, algo, args.sweep_trials, args.sweep_iterations)
                rows.append(row)
                print(
                    f"{row['sweep_trials']} sweep trials of {env} {algo}, "
                    f"{row['iterations_per_trial']} iterations each: "
                    f"first {row['first_trial_s']} s; later trials {row['later_trial_s_shared']} s sharing the "
                    f"programs, {row['later_trial_s_per_trial_compile']} s compiling each ({row['speedup']}x)",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
