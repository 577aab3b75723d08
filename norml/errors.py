"""The package's error types: one base the command line catches once.

Every error a user can cause (a bad config value, an unknown env, a missing or corrupt run
directory, a checkpoint that does not fit) is a `NormlError`; its message names the problem.
`NonFiniteError` is not one: it reports a training that diverged (exit code 3), not bad input.

The other subclasses live beside the code that raises them, each also a `ValueError`:
`CheckpointError` (norml.training.checkpoint), `RunDirError` (norml.training.train),
`DeployError` (norml.deploy), `FiguresError` (norml.figures), `ExperimentError`
(norml.experiments), `SweepError` (norml.sweep) and `CliError` (norml.cli.common).
"""

from __future__ import annotations


class NormlError(Exception):
    """Bad input to norml: the message names the problem and how to fix it."""


class ConfigError(NormlError, ValueError):
    """A config value or file that cannot be used; the message names the problem."""


class UnknownEnvError(NormlError, ValueError):
    """An env name that no registration (built in, `MODULE:NAME` or entry point) provides."""


class NonFiniteError(RuntimeError):
    """Training produced a NaN or Inf; nothing of that iteration was saved."""
