"""The prepared GPU check: what this library does on a GPU machine, measured in one bounded run.

    benchmarks/gpu_check.sh --out gpu_check.json         # venv, jax with CUDA, norml[mjx], then this
    python benchmarks/gpu_check.py --out gpu_check.json  # in a venv that has them
    python benchmarks/gpu_check.py --dry --out dry.json  # the same stages on the CPU at tiny sizes
                                                         # (stages 2 and 3 on the half cheetah alone)

Stages, in order, each within its share of --budget (benchmarks/README.md has the details):

1. device: jax's devices and backend, the GPU's name, package versions.
2. agreement: MJX against mujoco-batch on the half cheetah and the hopper (the same initial
   states, the same actions): the largest |difference| of qpos and qvel, pass/fail against
   --tolerance.
3. throughput: env-steps/s of the half cheetah and the hopper at their training batch sizes on
   MJX (and on mujoco-batch beside it), compile and steady-state seconds apart.
4. meta_iteration: NoRML's seconds per meta-iteration on halfcheetah-motor (sim_backend=mjx),
   point-shaped and cartpole-sensor, compile and steady-state seconds apart.
5. seeds: seconds per iteration of the --seeds vmapped in one program against one seed.

The JSON report (--out) is rewritten atomically after every measurement, so that a run cut
off still reports what it measured. Exit status: 0 when no stage failed, 1 when one did, 143
when SIGTERM (gpu_check.sh's time limit) or Ctrl-C stopped the check.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

DEFAULT_BUDGET_S = 420.0  # with the install, gpu_check.sh fits 8 minutes on one H100
DEFAULT_TOLERANCE = 1e-3  # MJX (float32) against C MuJoCo (float64) over 10 env steps, as the env tests
# robot -> the family whose training batch (tasks x rollouts per task) stage 3 simulates
ROBOT_FAMILIES = {"halfcheetah": "halfcheetah-motor", "hopper": "hopper-swap"}
TRAINING_ENVS = ("halfcheetah-motor", "point-shaped", "cartpole-sensor")
SEEDS_ENV = "halfcheetah-motor"
VERSIONED_PACKAGES = (
    "jax",
    "jaxlib",
    "jax-cuda12-plugin",
    "jax-cuda12-pjrt",
    "jax-cuda13-plugin",
    "jax-cuda13-pjrt",
    "mujoco",
    "mujoco-mjx",
    "optax",
    "numpy",
    "gymnasium",
)


@dataclass(frozen=True)
class Sizes:
    """How big each stage's measurements are: the GPU sizes, or --dry's tiny CPU ones."""

    robots: tuple[str, ...]  # the robots of stages 2 and 3 (keys of ROBOT_FAMILIES)
    simulation_optimization_level: int | None  # XLA's CPU backend level of their programs; None: norml's
    agreement_envs: int
    agreement_steps: int
    throughput_steps: int
    throughput_batch: tuple[int, int] | None  # (tasks, rollouts per task); None: the env's training batch
    throughput_repeats: int
    training_overrides: dict[str, Any]  # over every preset in stages 4 and 5
    training_iterations: dict[str, int]  # env -> iterations per timed call (1 where not named)
    training_repeats: int  # timed calls after the first
    cheetah_backend: str  # halfcheetah-motor's sim_backend in stages 4 and 5
    stage_minimum_s: float  # a stage given less than this is skipped (the device stage never is)


GPU_SIZES = Sizes(
    robots=tuple(ROBOT_FAMILIES),
    simulation_optimization_level=None,
    agreement_envs=4,
    agreement_steps=10,
    throughput_steps=200,
    throughput_batch=None,
    throughput_repeats=3,
    training_overrides={},
    # a cheetah iteration simulates 400k env steps; the point and cartpole ones take milliseconds
    training_iterations={"point-shaped": 20, "cartpole-sensor": 20},
    training_repeats=1,
    cheetah_backend="mjx",
    stage_minimum_s=20.0,
)
# One simulation program per robot and backend serves stages 2 and 3 (4 envs, 10 steps each), on
# the half cheetah alone (MJX's hopper takes twice its minutes to compile on 2 CPU cores, and the
# env tests compare the hopper's backends), and the cheetah trains on mujoco-batch: an MJX
# training program takes minutes to compile on 2 CPU cores.
DRY_SIZES = Sizes(
    robots=("halfcheetah",),
    # LLVM's -O0 halves the MJX compile on the CPU (~70 s against ~150 s, measured on 2 busy
    # cores); the 10 steps then run in 2 s instead of 1
    simulation_optimization_level=0,
    agreement_envs=4,
    agreement_steps=10,
    throughput_steps=10,
    throughput_batch=(2, 2),
    throughput_repeats=2,
    training_overrides={"num_tasks": 2, "rollouts_per_task": 2, "horizon": 5, "eval_tasks": 2},
    training_iterations={},
    training_repeats=1,
    cheetah_backend="mujoco-batch",
    stage_minimum_s=1.0,
)


class Terminated(BaseException):
    """SIGTERM arrived (gpu_check.sh's time limit): the current stage is recorded as cut off."""


# ---------------------------------------------------------------------------- measurements
def device_facts() -> dict[str, Any]:
    """jax's backend and devices, the GPU's name (None without one) and the versions that matter.

    Returns a JSON-ready dict; with `nvidia-smi` on the PATH, also its name, driver and memory line.
    """
    import jax

    import norml
    from norml.run_dir import package_versions

    devices = jax.devices()
    gpus = [d for d in devices if d.platform == "gpu"]
    facts: dict[str, Any] = {
        "backend": jax.default_backend(),
        "devices": [str(d) for d in devices],
        "device_kinds": sorted({d.device_kind for d in devices}),
        "gpu_name": gpus[0].device_kind if gpus else None,
        "norml": norml.__version__,
        "versions": package_versions(VERSIONED_PACKAGES),
        # None: the backend's default (on NVIDIA GPUs since Ampere, float32 products in TF32)
        "default_matmul_precision": jax.config.values.get("jax_default_matmul_precision"),
        "x64": bool(jax.config.values.get("jax_enable_x64")),
    }
    stats = devices[0].memory_stats() if hasattr(devices[0], "memory_stats") else None
    if stats and "bytes_limit" in stats:
        facts["memory_limit_gib"] = round(stats["bytes_limit"] / 2**30, 2)
    if shutil.which("nvidia-smi"):
        query = ["nvidia-smi", "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"]
        done = subprocess.run(query, capture_output=True, text=True, timeout=30, check=False)
        facts["nvidia_smi"] = done.stdout.strip().splitlines() or done.stderr.strip()
    return facts


def make_robot(name: str, sim_backend: str):
    """The task-free robot `name` ("halfcheetah", or "hopper", "walker2d", "ant") on `sim_backend`.

    Returns a `norml.envs.mujoco_robot.MujocoRobot` (cheap: MuJoCo loads when a step is traced).
    """
    if name == "halfcheetah":
        from norml.envs.halfcheetah import HalfCheetah

        return HalfCheetah(sim_backend)
    from norml.envs import locomotion

    return locomotion.robot(name, sim_backend)


@functools.cache
def simulation_program(robot, optimization_level: int | None = None) -> Callable:
    """The jitted (keys (n,), actions (steps, n, nu)) -> (initial sims, sims after each step) of `robot`.

    n episodes reset from `keys`, then all stepped by the same actions. `done` is cleared after
    every step so that every backend simulates every episode every step (mujoco-batch would stop
    a terminated one). One program per robot (robots hash by spec and backend), shared by stages.
    `optimization_level` sets XLA's CPU backend optimization level (None: norml's compiler options).
    """
    import jax
    import jax.numpy as jnp

    from norml.training.programs import compiler_options

    def run(keys, actions):
        state, _ = jax.vmap(robot.reset, in_axes=(0, None))(keys, None)

        def step(state, action):
            result = jax.vmap(robot.step, in_axes=(0, 0, None))(state, action, None)
            state = result.state._replace(done=jnp.zeros_like(result.state.done))
            return state, state.sim

        return state.sim, jax.lax.scan(step, state, actions)[1]

    options = (
        compiler_options() if optimization_level is None else {"xla_backend_optimization_level": optimization_level}
    )
    return jax.jit(run, compiler_options=options)


def joint_state(robot, sims):
    """(qpos (..., nq), qvel (..., nv)) as float64 numpy from a batch of `robot`'s simulator states."""
    import numpy as np

    if robot.backend_name == "mujoco-batch":
        return robot.backend.decode(sims)
    return np.asarray(sims.qpos, np.float64), np.asarray(sims.qvel, np.float64)


def simulation_inputs(robot, num_envs: int, steps: int, seed: int = 0):
    """(reset keys (num_envs,), actions (steps, num_envs, nu)): U(-1.2, 1.2), so some get clipped."""
    import jax

    keys = jax.random.split(jax.random.key(seed), num_envs)
    shape = (steps, num_envs, robot.action_size)
    return keys, jax.random.uniform(jax.random.key(seed + 1), shape, minval=-1.2, maxval=1.2)


def backend_agreement(
    robot_name: str,
    num_envs: int,
    steps: int,
    tolerance: float,
    seed: int = 0,
    optimization_level: int | None = None,
) -> dict[str, Any]:
    """MJX against mujoco-batch on `robot_name`: `num_envs` episodes from the same reset keys, `steps`
    env steps of the same actions (`simulation_program`s of `optimization_level`).

    Returns the largest |MJX - mujoco-batch| of the initial state, of qpos and of qvel (over
    episodes and coordinates, overall and per step), and `passed`: both maxima within `tolerance`.
    """
    import jax
    import numpy as np

    trajectories = {}
    for backend in ("mujoco-batch", "mjx"):
        robot = make_robot(robot_name, backend)
        program = simulation_program(robot, optimization_level)
        initial, after = jax.device_get(program(*simulation_inputs(robot, num_envs, steps, seed)))
        trajectories[backend] = joint_state(robot, initial), joint_state(robot, after)
    (initial_ref, (qpos_ref, qvel_ref)), (initial_mjx, (qpos_mjx, qvel_mjx)) = trajectories.values()
    qpos_diff = np.abs(qpos_mjx - qpos_ref).max(axis=(1, 2))  # per step
    qvel_diff = np.abs(qvel_mjx - qvel_ref).max(axis=(1, 2))
    initial_diff = max(float(np.abs(m - r).max()) for m, r in zip(initial_mjx, initial_ref, strict=True))
    worst_qpos, worst_qvel = float(qpos_diff.max()), float(qvel_diff.max())
    return {
        "robot": robot_name,
        "envs": num_envs,
        "steps": steps,
        "tolerance": tolerance,
        "initial_state_max_abs_diff": initial_diff,
        "qpos_max_abs_diff": worst_qpos,
        "qvel_max_abs_diff": worst_qvel,
        "qpos_max_abs_diff_per_step": qpos_diff.tolist(),
        "qvel_max_abs_diff_per_step": qvel_diff.tolist(),
        "passed": bool(worst_qpos <= tolerance and worst_qvel <= tolerance),  # False on NaN
    }


def time_program(program: Any, args: tuple, repeats: int) -> dict[str, float]:
    """Seconds to trace and compile a jitted `program` for `args`, of its first call, and its steady
    state (the best of `repeats` later calls). Returns {compile_s, first_call_s, steady_s}."""
    import jax

    start = time.perf_counter()
    compiled = program.lower(*args).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    first_call_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return {"compile_s": compile_s, "first_call_s": first_call_s, "steady_s": min(times)}


def training_batch(env: str) -> tuple[int, int]:
    """(num_tasks, rollouts_per_task) of `env`'s NoRML preset."""
    from norml.presets import resolve_config

    config = resolve_config(env, "norml")
    return config.num_tasks, config.rollouts_per_task


def simulation_throughput(
    robot_name: str,
    sim_backend: str,
    num_envs: int,
    steps: int,
    repeats: int,
    seed: int = 0,
    optimization_level: int | None = None,
) -> dict[str, Any]:
    """Env-steps/s of `num_envs` episodes of `robot_name` on `sim_backend`, `steps` env steps a call
    (its `simulation_program` of `optimization_level`).

    Returns the `time_program` seconds and env_steps_per_s (num_envs * steps over the steady state).
    """
    robot = make_robot(robot_name, sim_backend)
    program = simulation_program(robot, optimization_level)
    timing = time_program(program, simulation_inputs(robot, num_envs, steps, seed), repeats)
    return {
        "robot": robot_name,
        "sim_backend": sim_backend,
        "envs": num_envs,
        "steps": steps,
        **timing,
        "env_steps_per_s": num_envs * steps / timing["steady_s"],
    }


class TrainingProgram(NamedTuple):
    config: Any  # the resolved TrainConfig
    compiled: Any  # the compiled chunk runner: (state, iterations) -> (state, metrics)
    state: Any  # the initial TrainState, a leading seed axis
    init_s: float  # seconds of init_states (its own small program compiles)
    compile_s: float  # seconds to trace and compile the training program
    reused: bool  # compiled before, by an earlier measurement


@dataclass
class TrainingPrograms:
    """Compiled NoRML training programs, kept so that stage 5 re-times stage 4's one-seed program."""

    programs: dict[tuple, TrainingProgram] = field(default_factory=dict)

    def get(self, env: str, overrides: dict[str, Any], seeds: list[int]) -> TrainingProgram:
        """The one-device training program of NoRML on `env` (its preset under `overrides`) over
        `seeds` (vmapped when more than one), compiled here or before."""
        key = (env, json.dumps(overrides, sort_keys=True), tuple(seeds))
        if key in self.programs:
            return self.programs[key]._replace(reused=True)
        import jax

        from norml.learner import Hyperparams, MetaLearner
        from norml.presets import resolve_config
        from norml.training.programs import init_states, make_chunk_runner

        config = resolve_config(env, "norml", overrides=overrides)
        learner = MetaLearner.from_config(config)
        start = time.perf_counter()
        state = jax.block_until_ready(init_states(learner, Hyperparams.from_config(config), seeds))
        init_s = time.perf_counter() - start
        start = time.perf_counter()
        runner: Any = make_chunk_runner(learner, state)  # a jax.jit function
        compiled = runner.lower(state, config.iterations_per_call).compile()
        program = TrainingProgram(config, compiled, state, init_s, time.perf_counter() - start, False)
        self.programs[key] = program
        return program


def _timed_iterations(
    compiled, state, iterations: int, repeats: int, warm_up: bool = True
) -> tuple[float | None, float]:
    """(seconds of the first call, or None without `warm_up`; best seconds per iteration over
    `repeats` later calls)."""
    import jax

    first_call_s = None
    if warm_up:
        start = time.perf_counter()
        jax.block_until_ready(compiled(state, iterations))
        first_call_s = time.perf_counter() - start
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(state, iterations))
        best = min(best, time.perf_counter() - start)
    return first_call_s, best / iterations


def meta_iteration_seconds(
    programs: TrainingPrograms, env: str, overrides: dict[str, Any], iterations: int, repeats: int
) -> dict[str, Any]:
    """NoRML on `env` (its preset under `overrides`), seed 0: seconds of init_states, of tracing and
    compiling the training program, of its first call of `iterations` iterations, and the steady-state
    seconds per iteration (the best of `repeats` later calls); env_steps_per_s counts every slot of
    D_train and D_test, 2 M K H an iteration."""
    overrides = {**overrides, "iterations_per_call": iterations}
    program = programs.get(env, overrides, [0])
    first_call_s, per_iteration = _timed_iterations(program.compiled, program.state, iterations, repeats)
    config = program.config
    env_steps = 2 * config.num_tasks * config.rollouts_per_task * config.horizon
    return {
        "env": env,
        "env_kwargs": config.env_options,
        "batch": f"{config.num_tasks}x{config.rollouts_per_task}x{config.horizon}",
        "iterations_per_call": iterations,
        "init_s": program.init_s,
        "compile_s": program.compile_s,
        "first_call_s": first_call_s,
        "s_per_iteration": per_iteration,
        "env_steps_per_s": env_steps / per_iteration,
    }


def seeds_against_one(
    programs: TrainingPrograms, env: str, overrides: dict[str, Any], seeds: list[int], iterations: int, repeats: int
) -> dict[str, Any]:
    """Seconds per iteration of `seeds` vmapped in one program beside one seed (re-timed here, its
    program reused where stage 4 compiled it); speedup_over_sequential = S t(1) / t(S)."""
    overrides = {**overrides, "iterations_per_call": iterations}
    one = programs.get(env, overrides, [seeds[0]])
    _, one_seed = _timed_iterations(one.compiled, one.state, iterations, repeats, warm_up=not one.reused)
    every = programs.get(env, overrides, seeds)
    _, all_seeds = _timed_iterations(every.compiled, every.state, iterations, repeats)
    config = one.config
    return {
        "env": env,
        "env_kwargs": config.env_options,
        "batch": f"{config.num_tasks}x{config.rollouts_per_task}x{config.horizon}",
        "iterations_per_call": iterations,
        "seeds": len(seeds),
        "one_seed_compile_s": one.compile_s,
        "one_seed_program_reused": one.reused,
        "all_seeds_compile_s": every.compile_s,
        "s_per_iteration_one_seed": one_seed,
        "s_per_iteration_all_seeds": all_seeds,
        "speedup_over_sequential": len(seeds) * one_seed / all_seeds,
    }


# ---------------------------------------------------------------------------- stages
@dataclass(frozen=True)
class Stage:
    name: str
    share: float  # of the budget left when it starts, among the stages still to run
    dry_share: float  # the same with --dry, where the two MJX compiles of stage 2 take the most
    run: Callable[[StageRun], dict[str, Any] | None]
    always_runs: bool = False  # runs whatever the budget (costs about a second)


class StageRun:
    """One stage in progress: its deadline, its results, each measurement recorded as it ends."""

    def __init__(self, check: Check, record: dict[str, Any], deadline: float):
        self.check, self.record, self.deadline = check, record, deadline
        self.sizes, self.args = check.sizes, check.args

    def time_left(self) -> float:
        return self.deadline - time.monotonic()

    def measure(self, key: str, measurement: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        """Run `measurement` as the item `key` of this stage's results, unless the stage's time is
        spent (then it is "skipped"); an exception makes it "failed" with its text, a result that
        sets its own "status" keeps it. The report is written after each item."""
        results = self.record["results"]
        if self.time_left() <= 0:
            results[key] = {"status": "skipped", "note": "the stage's share of the budget was spent"}
        else:
            results[key] = {"status": "running"}
            self.check.write()
            start = time.perf_counter()
            try:
                results[key] = {"status": "ok", **measurement()}
            except Exception as exc:  # one failed measurement must not hide the others
                results[key] = {"status": "failed", **error_fields(exc)}
            except BaseException as exc:  # Terminated, KeyboardInterrupt: recorded, then raised on
                results[key] = {"status": "failed", **error_fields(exc)}
                raise
            finally:
                results[key]["seconds"] = time.perf_counter() - start
        self.check.log(f"{self.record['name']}: {key} {results[key]['status']}")
        self.check.write()
        return results[key]


def run_device(stage: StageRun) -> dict[str, Any]:
    facts = device_facts()
    if not stage.args.dry and facts["backend"] == "cpu":
        stage.record["results"] = facts
        stage.check.no_gpu = True
        raise RuntimeError("no GPU: jax's default backend is cpu (use --dry for the CPU check)")
    return facts


def run_agreement(stage: StageRun) -> None:
    sizes = stage.sizes
    for robot in sizes.robots:

        def measurement(robot=robot):
            result = backend_agreement(
                robot,
                sizes.agreement_envs,
                sizes.agreement_steps,
                stage.args.tolerance,
                optimization_level=sizes.simulation_optimization_level,
            )
            if not result["passed"]:
                result["status"] = "failed"
                result["error"] = (
                    f"MJX and mujoco-batch differ by up to {result['qpos_max_abs_diff']:.3g} (qpos) and "
                    f"{result['qvel_max_abs_diff']:.3g} (qvel) over {result['steps']} steps; "
                    f"tolerance {result['tolerance']}"
                )
            return result

        stage.measure(robot, measurement)


def run_throughput(stage: StageRun) -> None:
    sizes = stage.sizes
    for backend in ("mjx", "mujoco-batch"):  # MJX first: the number this check is for
        for robot in sizes.robots:

            def measurement(robot=robot, backend=backend):
                tasks, rollouts = sizes.throughput_batch or training_batch(ROBOT_FAMILIES[robot])
                return simulation_throughput(
                    robot,
                    backend,
                    tasks * rollouts,
                    sizes.throughput_steps,
                    sizes.throughput_repeats,
                    optimization_level=sizes.simulation_optimization_level,
                )

            stage.measure(f"{robot}/{backend}", measurement)


def training_overrides(sizes: Sizes, env: str) -> dict[str, Any]:
    """The overrides over `env`'s NoRML preset in stages 4 and 5 (the cheetah's sim_backend included)."""
    if env == "halfcheetah-motor":
        return {**sizes.training_overrides, "env_kwargs": {"sim_backend": sizes.cheetah_backend}}
    return dict(sizes.training_overrides)


def run_meta_iteration(stage: StageRun) -> None:
    sizes = stage.sizes
    for env in TRAINING_ENVS:
        stage.measure(
            env,
            functools.partial(
                meta_iteration_seconds,
                stage.check.programs,
                env,
                training_overrides(sizes, env),
                sizes.training_iterations.get(env, 1),
                sizes.training_repeats,
            ),
        )


def run_seeds(stage: StageRun) -> None:
    sizes = stage.sizes
    stage.measure(
        SEEDS_ENV,
        functools.partial(
            seeds_against_one,
            stage.check.programs,
            SEEDS_ENV,
            training_overrides(sizes, SEEDS_ENV),
            stage.args.seeds,
            sizes.training_iterations.get(SEEDS_ENV, 1),
            sizes.training_repeats,
        ),
    )


STAGES = (
    Stage("device", 0.02, 0.02, run_device, always_runs=True),
    Stage("agreement", 0.12, 0.40, run_agreement),
    Stage("throughput", 0.14, 0.08, run_throughput),
    Stage("meta_iteration", 0.42, 0.35, run_meta_iteration),
    Stage("seeds", 0.30, 0.15, run_seeds),
)


# ---------------------------------------------------------------------------- the report
def error_fields(exc: BaseException) -> dict[str, str]:
    """{"error": the exception's type and message, "traceback": its last frames}, for the report."""
    lines = traceback.format_exception(type(exc), exc, exc.__traceback__)
    return {"error": f"{type(exc).__name__}: {exc}"[:4000], "traceback": "".join(lines)[-4000:]}


def jsonable(value: Any) -> Any:
    """`value` with numpy scalars and arrays as Python values, tuples as lists, and non-finite
    floats as the strings "nan", "inf", "-inf" (JSON has no such numbers)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy scalars and arrays
        return jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


class Check:
    """The whole run: the budget, the report, and its atomic rewrites."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.sizes = DRY_SIZES if args.dry else GPU_SIZES
        if args.cheetah_backend:
            self.sizes = dataclasses.replace(self.sizes, cheetah_backend=args.cheetah_backend)
        self.start = time.monotonic()
        self.programs = TrainingPrograms()
        self.no_gpu = False
        self.report: dict[str, Any] = {
            "check": "norml benchmarks/gpu_check.py",
            "dry": bool(args.dry),
            "budget_s": args.budget,
            "started_at": _now(),
            "updated_at": _now(),
            "finished_at": None,
            "elapsed_s": 0.0,
            "complete": False,
            "machine": {
                "hostname": socket.gethostname(),
                "platform": platform.platform(),
                "python": sys.version.split()[0],
                "cpu_count": os.cpu_count(),
                "argv": sys.argv if args.argv is None else args.argv,
            },
            "sizes": dataclasses.asdict(self.sizes),
            "stages": [
                {"name": s.name, "status": "pending", "budget_s": None, "seconds": None, "results": {}} for s in STAGES
            ],
        }

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def log(self, message: str) -> None:
        print(f"[gpu_check {self.elapsed():6.1f} s] {message}", file=sys.stderr, flush=True)

    def write(self) -> None:
        """Rewrite the report at --out atomically (a temporary file renamed over it)."""
        from norml.fsutil import write_text_atomic

        self.report["updated_at"] = _now()
        self.report["elapsed_s"] = self.elapsed()
        write_text_atomic(Path(self.args.out), json.dumps(jsonable(self.report), indent=2) + "\n")

    def run(self) -> None:
        for index, stage in enumerate(STAGES):
            record = self.report["stages"][index]
            left = self.args.budget - self.elapsed()
            shares = [s.dry_share if self.args.dry else s.share for s in STAGES[index:]]
            allotment = max(0.0, left) * shares[0] / sum(shares)
            record["budget_s"] = allotment
            if self.no_gpu:
                record.update(status="skipped", note="no GPU (the device stage failed)")
            elif not stage.always_runs and allotment < self.sizes.stage_minimum_s:
                record.update(
                    status="skipped",
                    note=f"{allotment:.1f} s of the budget would be left for it, under its minimum "
                    f"{self.sizes.stage_minimum_s} s",
                )
            else:
                self._run_stage(stage, record, time.monotonic() + allotment)
            self.log(f"{stage.name}: {record['status']}")
            self.write()

    def _run_stage(self, stage: Stage, record: dict[str, Any], deadline: float) -> None:
        record["status"] = "running"
        self.write()
        start = time.perf_counter()
        try:
            flat = stage.run(StageRun(self, record, deadline))
            if flat is not None:
                record["results"] = flat
            record["status"] = _stage_status(record["results"])
            failed = [f"{k}: {v.get('error')}" for k, v in record["results"].items() if _item_status(v) == "failed"]
            if failed:
                record["error"] = "; ".join(failed)
        except BaseException as exc:  # Terminated and KeyboardInterrupt too: record them, then go on raising
            record.update(status="failed", **error_fields(exc))
            if not isinstance(exc, Exception):
                raise
        finally:
            record["seconds"] = time.perf_counter() - start


def _item_status(value: Any) -> str | None:
    return value.get("status") if isinstance(value, dict) else None


def _stage_status(results: dict[str, Any]) -> str:
    """ok when every measurement is; failed when one failed; skipped when all were; else partial."""
    statuses = [s for s in map(_item_status, results.values()) if s is not None]
    if "failed" in statuses:
        return "failed"
    if statuses and all(s == "skipped" for s in statuses):
        return "skipped"
    return "partial" if "skipped" in statuses else "ok"


# ---------------------------------------------------------------------------- the command
def _seeds(text: str) -> list[int]:
    from norml.cli.common import parse_seeds
    from norml.errors import NormlError

    try:
        return parse_seeds(text)
    except NormlError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line (`argv`, default sys.argv[1:]) as a Namespace, `argv` kept in it."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="gpu_check.json", help="the JSON report (default: %(default)s)")
    parser.add_argument(
        "--budget",
        type=float,
        default=DEFAULT_BUDGET_S,
        metavar="SECONDS",
        help="wall-clock budget of the whole check, shared among the stages (default: %(default)s)",
    )
    parser.add_argument("--dry", action="store_true", help="the same stages on the CPU at tiny sizes")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help="largest |MJX - mujoco-batch| of qpos and of qvel that passes (default: %(default)s)",
    )
    parser.add_argument(
        "--seeds", type=_seeds, default="0-4", help="the seeds vmapped in stage 5, e.g. 0-4 (default: %(default)s)"
    )
    parser.add_argument(
        "--cheetah-backend",
        choices=("mjx", "mujoco-batch"),
        help="halfcheetah-motor's sim_backend in stages 4 and 5 (default: mjx; with --dry, mujoco-batch)",
    )
    args = parser.parse_args(argv)
    args.argv = argv
    return args


STOPPED = 143  # the exit status of a check stopped by SIGTERM or Ctrl-C (128 + SIGTERM)


def main(argv: list[str] | None = None) -> int:
    """Run the check with the command line `argv`; returns the exit status: 0 when the check
    ran to its end and no stage failed, 1 when one failed, STOPPED when a signal stopped it."""
    args = parse_args(argv)
    if args.dry and "jax" not in sys.modules:
        os.environ["JAX_PLATFORMS"] = "cpu"  # the dry check is the CPU's, on any machine
    check = Check(args)
    check.write()
    previous, stopped = None, False
    if threading.current_thread() is threading.main_thread():

        def terminate(signum, frame):
            raise Terminated("SIGTERM: the time limit of gpu_check.sh")

        previous = signal.signal(signal.SIGTERM, terminate)
    try:
        check.run()
        check.report["complete"] = True
    except (Terminated, KeyboardInterrupt) as exc:
        stopped = True
        for record in check.report["stages"]:
            if record["status"] == "pending":
                record.update(status="skipped", note=f"the check was stopped: {type(exc).__name__}")
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        check.report["finished_at"] = _now()
        check.write()
    failed = [r["name"] for r in check.report["stages"] if r["status"] == "failed"]
    check.log(f"report: {args.out}; " + (f"failed: {', '.join(failed)}" if failed else "no stage failed"))
    return STOPPED if stopped else 1 if failed else 0


if __name__ == "__main__":
    status = main()
    if status == STOPPED:  # leave at once: the interpreter's teardown can crash beside an interrupted JAX
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)
