"""Data parallelism: the device mesh, multi-process start-up and host transfers.

A training's work is split over a 2-D mesh of devices with the axes

    seeds  the runs of `--seeds` (independent: no communication between them)
    tasks  the tasks of each meta-batch (the meta-gradient is averaged over them: a pmean)

`make_mesh` picks the split: as many devices on the seed axis as divide the number of seeds
(their greatest common divisor), the rest on the task axis, whose size must divide num_tasks
(and eval_tasks). The learner runs its per-task work on its shard of the tasks and averages
with XLA collectives (`norml.learner.MetaLearner.task_axis`); one device is no mesh at all, the
plain program, bit for bit.

Several processes (hosts, or one process per GPU) join through `jax.distributed`; each sees
the global mesh, simulates its own shards (a `pure_callback` such as mujoco-batch's runs in
the process that owns the shard) and only process 0 writes (`is_writer`).
"""

from __future__ import annotations

import math

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from norml.errors import ShardingError

SEEDS = "seeds"
TASKS = "tasks"


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    heartbeat_timeout: int = 60,
    initialization_timeout: int = 300,
) -> None:
    """Join a multi-process run (`jax.distributed.initialize`); call before any other JAX work.

    With `coordinator` ("HOST:PORT", process 0's address), `num_processes` and `process_id` are
    required; without, JAX detects the cluster itself (SLURM, Open MPI). On CPU the processes
    talk through gloo. A process that stops answering for `heartbeat_timeout` seconds makes the
    others fail instead of waiting forever in a collective.
    """
    explicit = (coordinator, num_processes, process_id)
    if any(v is not None for v in explicit) and any(v is None for v in explicit):
        raise ShardingError(
            "a multi-process run needs all three of --coordinator HOST:PORT, --num-processes N and "
            f"--process-id I (got coordinator={coordinator}, num_processes={num_processes}, process_id={process_id}); "
            "give none of them to let JAX detect SLURM or Open MPI"
        )
    if num_processes is not None and process_id is not None and not 0 <= process_id < num_processes:
        raise ShardingError(f"--process-id must be in 0..{num_processes - 1}, got {process_id}")
    if coordinator is not None and ":" not in coordinator:
        raise ShardingError(f"--coordinator must be HOST:PORT, got {coordinator!r}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator,
            num_processes,
            process_id,
            initialization_timeout=initialization_timeout,
            heartbeat_timeout_seconds=heartbeat_timeout,
        )
    except (RuntimeError, ValueError) as exc:
        raise ShardingError(f"could not join the multi-process run: {exc}") from exc


def is_writer() -> bool:
    """True in the one process that writes run directories and logs (process 0)."""
    return jax.process_index() == 0


def multi_process() -> bool:
    """Whether this process is one of several (`jax.distributed`)."""
    return jax.process_count() > 1


def make_mesh(num_seeds: int, num_tasks: int, eval_tasks: int = 0, devices: int | None = None) -> Mesh | None:
    """The (seeds, tasks) mesh over the first `devices` of `jax.devices()` (None: all of them).

    Returns None for one device (nothing to shard). Raises ShardingError when the task axis
    does not divide num_tasks or eval_tasks, or when more devices are asked for than exist.
    """
    available = jax.devices()
    count = len(available) if devices is None else devices
    if count < 1 or count > len(available):
        raise ShardingError(f"--devices must be in 1..{len(available)} (the devices JAX sees), got {count}")
    if multi_process() and count != len(available):
        raise ShardingError(
            f"a multi-process run uses every device of every process ({len(available)}), got --devices {count}"
        )
    if count == 1:
        return None
    seed_axis = math.gcd(num_seeds, count)
    task_axis = count // seed_axis
    for what, value in (("num_tasks", num_tasks), ("eval_tasks", eval_tasks)):
        if value % task_axis:
            raise ShardingError(
                f"{what}={value} does not divide over the {task_axis} devices of the task axis "
                f"({count} devices, {seed_axis} of them on the seed axis for {num_seeds} seed(s)): "
                f"choose {what} as a multiple of {task_axis}, or fewer devices with --devices"
            )
    grid = np.asarray(available[:count], dtype=object).reshape(seed_axis, task_axis)
    return Mesh(grid, (SEEDS, TASKS))


def _map_arrays(fn, tree):
    """`fn` on every array of `tree`; a PRNG key leaf goes through `fn` as its key data and stays a typed key."""

    def one(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(fn(jax.random.key_data(x)), impl=jax.random.key_impl(x))
        return fn(x)

    return jax.tree_util.tree_map(one, tree)


def place(tree, mesh: Mesh, spec: PartitionSpec):
    """Host (or single-device) values, identical in every process, as global arrays laid out by `spec`."""
    sharding = NamedSharding(mesh, spec)

    def one(x):
        value = np.asarray(x)
        return jax.make_array_from_callback(value.shape, sharding, lambda index: value[index])

    return _map_arrays(one, tree)


def to_host(tree):
    """Every leaf of a (possibly multi-process, sharded) pytree as a whole numpy array, in every process
    (PRNG keys stay typed keys).

    A collective when several processes run: all of them must call it at the same point.
    """

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return _map_arrays(one, tree)


def barrier(name: str) -> None:
    """Wait until every process reaches the barrier `name` (nothing to wait for in one process)."""
    if multi_process():
        multihost_utils.sync_global_devices(name)


def any_process(flag: bool) -> bool:
    """True if `flag` is true in any process (a collective when several run; else `flag`)."""
    if not multi_process():
        return flag
    return bool(np.any(multihost_utils.process_allgather(np.asarray([flag]))))
