"""Finding and reading run directories: a run is config.json ({"config": {...}}) and metrics.jsonl.

The seeds of an (env, algo) group are its runs. Files are read through norml.run_dir (its crash
rules for metrics.jsonl); checkpoints are read here too; their errors turn into FiguresError.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from norml import run_dir
from norml.algorithms import ALGORITHMS
from norml.config import TrainConfig
from norml.errors import NormlError

ALGO_ORDER = ("norml", "maml-laf", "maml-offset", "maml", "dr")


class FiguresError(NormlError, ValueError):
    """Runs that cannot be found or read, or an unusable output directory; one line."""


@dataclass
class Run:
    """A run directory read: `path` (where it is read from), its config and metrics rows, and
    `name`, how reports and figure data name it: its path relative to the folder it was found
    in (see `find_runs`), so that a committed report names no folder of the machine it ran on."""

    path: Path
    config: TrainConfig
    metrics: list[dict] = field(default_factory=list)
    name: str = ""

    def __post_init__(self):
        if not self.name:
            self.name = self.path.as_posix()

    @property
    def env(self) -> str:
        """The config's env name."""
        return self.config.env

    @property
    def algo(self) -> str:
        """The config's algorithm."""
        return self.config.algo

    @property
    def seed(self) -> int:
        """The config's seed."""
        return self.config.seed

    @property
    def group(self) -> str:
        """What the run's seeds are grouped under: its algorithm, or `oracle-<i>` for an oracle
        (a run trained on held-out task i alone, config `single_task`)."""
        return f"oracle-{self.config.single_task}" if self.config.single_task >= 0 else self.algo

    @property
    def label(self) -> str:
        """`<group> seed <seed>`, how figures name the run."""
        return f"{self.group} seed {self.seed}"


def paper_name(algo: str) -> str:
    """The paper's name of `algo` ("NoRML w/o offset" for `maml-laf`); other names unchanged."""
    return ALGORITHMS[algo].paper_name if algo in ALGORITHMS else algo


def _algo_key(algo: str) -> tuple:
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), algo)


def load_run(path: str | Path) -> Run:
    """A run directory's config and metrics rows; FiguresError if it cannot be read."""
    path = Path(path)
    try:
        return Run(path, run_dir.read_config(path), run_dir.read_metrics(path))
    except run_dir.RunDirError as exc:
        raise FiguresError(str(exc)) from None


def _is_run(path: Path) -> bool:
    return run_dir.is_run(path)


def _runs_below(root: Path) -> list[Path]:
    """The runs one or two levels below the folder `root`, sorted by path at each level."""
    below = []
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        if _is_run(child):
            below.append(child)
        else:
            below.extend(sorted(g for g in child.iterdir() if g.is_dir() and _is_run(g)))
    return below


def names_base(paths: list[str | Path]) -> Path:
    """The folder that run names are relative to: the one folder given (an experiment folder),
    the deepest folder holding every path given, or the parent of the one run given alone.
    Absolute, symlinks kept (a linked run is named where it is linked)."""
    given = [Path(os.path.abspath(p)) for p in paths]
    base = Path(os.path.commonpath(given))
    return base.parent if base in given and _is_run(base) else base


def find_runs(paths: list[str | Path]) -> list[Run]:
    """Runs named directly, or found one or two levels below the given folders; each Run's
    `name` is its path relative to `names_base(paths)` (`dr/seed_0` in an experiment folder)."""
    found: list[Path] = []
    for given in paths:
        root = Path(given)
        if not root.exists():
            raise FiguresError(f"{str(root)!r} does not exist")
        if not root.is_dir():
            raise FiguresError(f"{str(root)!r} is not a directory")
        if _is_run(root):
            found.append(root)
            continue
        below = _runs_below(root)
        if not below:
            raise FiguresError(f"no runs found in {str(root)!r} (no config.json in it or one or two levels below)")
        found.extend(below)
    base = names_base(paths)
    seen, runs = set(), []
    for path in found:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            run = load_run(path)
            run.name = Path(os.path.relpath(os.path.abspath(path), base)).as_posix()
            runs.append(run)
    if not runs:
        raise FiguresError("no runs found")
    return runs


def group_runs(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    """(env, algo) -> its runs (the seeds), sorted by seed; oracles group as `oracle-<i>` (Run.group)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.env, run.group), []).append(run)
    return {
        k: sorted(v, key=lambda r: (r.seed, str(r.path)))
        for k, v in sorted(groups.items(), key=lambda kv: (kv[0][0], _algo_key(kv[0][1])))
    }


def by_env(runs: list[Run]) -> dict[str, dict[str, list[Run]]]:
    """env -> algo -> its runs, envs sorted by name and algorithms in ALGO_ORDER."""
    groups = group_runs(runs)
    envs = sorted({env for env, _ in groups})
    return {env: {algo: rs for (e, algo), rs in groups.items() if e == env} for env in envs}


# ---------------------------------------------------------------------------------- checkpoints
def load_checkpoint(run: Run, step: int | None = None):
    """(TrainState, iteration) of a checkpoint (the latest by default); FiguresError if damaged."""
    from norml.training import checkpoint

    try:
        state, _ = checkpoint.load(run_dir.checkpoint_dir(run.path, step), run.config)
    except run_dir.CheckpointError as exc:
        raise FiguresError(str(exc)) from None
    return state, int(state.iteration)


def has_checkpoint(run: Run) -> bool:
    """Whether the run directory holds a checkpoint."""
    return run_dir.has_checkpoint(run.path)


def available_checkpoints(run: Run) -> list[int]:
    """The iterations of the run's kept checkpoints, in order."""
    return run_dir.available(run.path)


def first_with_checkpoint(groups: dict[str, list[Run]], algos: tuple[str, ...]) -> dict[str, Run]:
    """algo -> its first run (the lowest seed) that has a checkpoint, for the algos that have one."""
    chosen: dict[str, Run] = {}
    for algo in algos:
        with_checkpoint = [r for r in groups.get(algo, []) if has_checkpoint(r)]
        if with_checkpoint:
            chosen[algo] = with_checkpoint[0]
    return chosen
