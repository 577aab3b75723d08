"""What the command modules share: exit codes, `CliError`, the parser that raises it, helpers.

This module (and the rest of norml.cli) is the top layer: nothing else in norml imports it.
"""

from __future__ import annotations

import argparse
from dataclasses import fields
from typing import Any

from norml.algorithms import ALGORITHMS
from norml.config import TrainConfig
from norml.errors import NormlError

EXIT_USAGE = 2  # bad input of any kind (a NormlError): one line on stderr, no traceback
EXIT_NONFINITE = 3  # training diverged: not a usage error, but a clean stop
EXIT_PROCESS_LOST = 4  # another process of a multi-process run died: resume every process
EXIT_INTERRUPTED = 130  # Ctrl-C


class CliError(NormlError):
    """A user error on the command line: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors raise CliError (one line) instead of exiting, and
    which takes no abbreviation of a flag (`--lr` is not silently `--lr-schedule`)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, not usage + traceback
        raise CliError(message)


def env_names() -> tuple[str, ...]:
    from norml import envs

    return envs.names()


def overview() -> str:
    """The envs, algorithms and presets, for the epilog of `norml --help` and `norml train --help`."""
    from norml.presets import preset_names

    algos = "\n".join(f"  {a.name:<12} {a.paper_name:<18} {a.summary}" for a in ALGORITHMS.values())
    return (
        f"environments:\n  {', '.join(env_names())}\n\nalgorithms:\n{algos}\n\n"
        f"presets (env/algo: the reference's hyperparameters on the paper's envs, ours on the MuJoCo families):\n"
        f"  {', '.join(preset_names())}"
    )


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,3,7' -> [0, 3, 7]; '1-2,5' -> [1, 2, 5]."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                seeds.extend(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise CliError(f"--seeds must look like 0-4 or 0,3,7, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise CliError(f"--seeds must name distinct seeds >= 0, got {text!r}")
    return seeds


def parse_counts(text: str, flag: str) -> tuple[int, ...]:
    """'1,5,25' -> (1, 5, 25): a comma-separated list of integers >= 1 given as `flag`."""
    try:
        counts = tuple(int(k) for k in text.split(","))
    except ValueError:
        raise CliError(f"{flag} must be a comma-separated list of integers, got {text!r}") from None
    if min(counts) < 1:
        raise CliError(f"{flag} must be integers >= 1, got {text!r}")
    return counts


def add_rollout_counts_arg(parser: argparse.ArgumentParser) -> None:
    """--rollout-counts K,K,...: the adaptation rollouts of the rollout-count figure (Fig. 7)."""
    parser.add_argument(
        "--rollout-counts",
        metavar="K,K,...",
        help="adaptation rollouts of the rollout-count figure (default 1,2,5,10,25,50, the paper's Fig. 7); "
        "each K compiles its own evaluation",
    )


def rollout_counts(args: argparse.Namespace) -> tuple[int, ...] | None:
    """The parsed --rollout-counts, or None when it is not given (the figures' default)."""
    return None if args.rollout_counts is None else parse_counts(args.rollout_counts, "--rollout-counts")


def require_positive(flag: str, value: int) -> None:
    if value < 1:
        raise CliError(f"{flag} must be >= 1, got {value}")


def add_config_fields(parser, skip: tuple[str, ...], shown: dict[str, str]) -> None:
    """`--field-name V` for each TrainConfig field not in `skip` (stored as `field_<name>`); the
    fields in `shown` (name -> metavar) are in the usage with their help, the others hidden."""
    for f in fields(TrainConfig):
        if f.name in skip:
            continue
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            dest="field_" + f.name,
            metavar=shown.get(f.name, "V"),
            help=f.metadata["doc"] if f.name in shown else argparse.SUPPRESS,
        )


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config fields given on the command line (see `add_config_fields`)."""
    return {
        name[len("field_") :]: value
        for name, value in vars(args).items()
        if name.startswith("field_") and value is not None
    }


def add_parallel_args(parser) -> None:
    """--devices and the multi-process flags (see norml.parallel and `start_parallel`)."""
    group = parser.add_argument_group("devices and processes")
    group.add_argument(
        "--devices", type=int, metavar="N", help="shard the tasks (and seeds) over the first N devices (default: all)"
    )
    group.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="join a multi-process run whose process 0 listens at HOST:PORT (with --num-processes, --process-id)",
    )
    group.add_argument("--num-processes", type=int, metavar="N", help="processes of the multi-process run")
    group.add_argument("--process-id", type=int, metavar="I", help="this process's index, 0..N-1 (0 writes)")
    group.add_argument(
        "--distributed",
        action="store_true",
        help="join a multi-process run that JAX detects from its launcher (SLURM's srun, Open MPI's mpirun)",
    )
    group.add_argument(
        "--heartbeat-timeout",
        type=int,
        default=60,
        metavar="S",
        help="a process silent for S seconds stops the others with an error (default 60)",
    )


def start_parallel(args: argparse.Namespace) -> int | None:
    """Join the multi-process run the flags ask for (before any JAX work); returns --devices."""
    from norml import parallel

    if args.devices is not None:
        require_positive("--devices", args.devices)
    explicit = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed or any(v is not None for v in explicit):
        require_positive("--heartbeat-timeout", args.heartbeat_timeout)
        parallel.initialize(*explicit, heartbeat_timeout=args.heartbeat_timeout)
    return args.devices
