"""The package's error types: one base the command line catches once.

Every error a user can cause (a bad config value, an unknown env, a missing or corrupt run
directory, a checkpoint that does not fit) is a `NormlError`; its message names the problem.
`NonFiniteError` is not one: it reports a training that diverged (exit code 3), not bad input;
nor is `ProcessLost` (exit code 4), a multi-process training that lost a process; nor is
`Preempted`, a training stopped by SIGTERM or SIGINT with a checkpoint to resume from
(exit code 128 + the signal's number: 143 or 130).

The other subclasses live beside the code that raises them, each also a `ValueError`:
`CheckpointError` and `RunDirError` (norml.run_dir), `DeployError` (norml.deploy),
`FiguresError` (norml.figures), `SweepError` (norml.sweep) and `CliError` (norml.cli.common).
Packages built on norml subclass it too, so that `norml` reports their errors the same way.
"""

from __future__ import annotations

import signal
from pathlib import Path


class NormlError(Exception):
    """Bad input to norml: the message names the problem and how to fix it."""


class ConfigError(NormlError, ValueError):
    """A config value or file that cannot be used; the message names the problem."""


class UnknownEnvError(NormlError, ValueError):
    """An env name that no registration (built in, `MODULE:NAME` or entry point) provides."""


class ShardingError(NormlError, ValueError):
    """A device or process layout that cannot run the training (norml.parallel)."""


class NonFiniteError(RuntimeError):
    """Training produced a NaN or Inf; nothing of that iteration was saved."""


class ProcessLost(RuntimeError):
    """Another process of a multi-process training died (or its host went away) mid-run.

    The run stays as its last checkpoint left it; resuming every process continues from there.
    `norml train` exits 4 on it.
    """


class Preempted(BaseException):
    """Training stopped on SIGTERM or SIGINT: the running chunk finished and the iteration it
    reached was checkpointed (every seed's, at the same iteration); `--resume` continues exactly.

    A BaseException, as KeyboardInterrupt is, so that an `except Exception` around a training
    does not swallow a request to stop. `exit_code` is 128 + the signal's number (143 for
    SIGTERM, 130 for SIGINT), what a shell reports for a process the signal ended, and what
    `norml train` exits with.
    """

    def __init__(self, signum: int, iteration: int, out_dir: str | Path | None):
        super().__init__(signum, iteration, out_dir)
        self.signum, self.iteration, self.out_dir = signum, iteration, out_dir

    @property
    def exit_code(self) -> int:
        """128 + the signal's number: what `norml train` exits with."""
        return 128 + self.signum

    def __str__(self) -> str:
        name = signal.Signals(self.signum).name
        return (
            f"{name}: training stopped after iteration {self.iteration}, checkpointed in {str(self.out_dir)!r}; "
            f"continue with: norml train --resume {self.out_dir}"
        )
