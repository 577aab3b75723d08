"""The run directory: the one place that knows its files and their rules.

    DIR/config.json               {"config": {...}, "norml_version": ..., "versions": {...}, ...}
    DIR/metrics.jsonl             one JSON row per iteration, appended chunk by chunk
    DIR/checkpoints/step_<i>/     one checkpoint (its bytes: norml.training.checkpoint)
    DIR/checkpoints/latest        the name of the newest complete checkpoint
    DIR/seed_<s>/                 a multi-seed run: each seed is a run directory of its own
    DIR/.lock                     flock()ed while a training writes DIR (the kernel drops it if that dies)

Crash rules of metrics.jsonl, the same for every reader: rows are appended whole, so a crash
can only cut the last line; a last line that is not valid JSON ends the rows, the rows before
it stand. Any other line that is not a JSON row with an integer "iteration" is damage and an
error, unless it lies past `upto` (rows after a resume's checkpoint are dropped and redone).

Checkpoint rules: a checkpoint directory is written under a temporary name, flushed, then
renamed, and only then does `latest` move (`write_checkpoint`): a crash at any moment leaves the
previous checkpoint intact and current, and so does a failed write (a full disk), reported as a
RunDirError. The newest `keep` checkpoints are kept.

Training, figures, experiments, the command line and deploy read and write run directories
through this module: it owns a checkpoint's files (their names, their publication, their
lookup), norml.training.checkpoint their bytes (encoding and loading a state). A training holds
its directory through `RunDir`: checked and locked once, resumed, its config.json,
metrics.jsonl and checkpoints written, a multi-seed run's seed_<s>/ children aligned.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib.metadata
import json
import os
import platform
import shutil
import sys
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import norml
from norml.config import TrainConfig
from norml.errors import NormlError
from norml.fsutil import (
    read_json,
    writable_dir_problem,
    write_bytes_atomic,
    write_bytes_synced,
    write_dir_atomic,
    write_text_atomic,
)

CONFIG = "config.json"
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"
LATEST = "latest"
STEP_PREFIX = "step_"
SEED_PREFIX = "seed_"
LOCK = ".lock"
CHECKPOINT_FILES = ("meta.json", "arrays.npz")
# the installed versions recorded in config.json: what a run's numbers depend on
RECORDED_PACKAGES = ("jax", "jaxlib", "optax", "numpy", "mujoco", "gymnasium")


class RunDirError(NormlError, ValueError):
    """A run directory that cannot be used or read (it exists, cannot be written, or is damaged)."""


class CheckpointError(NormlError, ValueError):
    """A checkpoint that is missing, damaged or incompatible; the message says which."""


def _where(path: Path) -> str:
    return f"run {str(path)!r}"


# ---------------------------------------------------------------------------------- config.json
def is_run(path: str | Path) -> bool:
    """Whether `path` holds a run (a config.json)."""
    return (Path(path) / CONFIG).is_file()


def prepare(out_dir: str | Path, force: bool) -> Path:
    """The directory for a new run; RunDirError if it holds a run (without `force`) or is unwritable."""
    out = Path(out_dir)
    if out.is_dir() and (out / CONFIG).exists() and not force:
        raise RunDirError(f"run directory {str(out)!r} already holds a run; choose another --out or pass --force")
    problem = writable_dir_problem(out, "output directory")
    if problem:
        raise RunDirError(problem)
    return out


def package_versions(names: tuple[str, ...] = RECORDED_PACKAGES) -> dict[str, str]:
    """name -> installed version (from the distribution's metadata), or 'not installed'."""
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def run_metadata(config: TrainConfig) -> dict[str, Any]:
    """config.json's content: the resolved config and the versions it runs with."""
    import jax

    return {
        "norml_version": norml.__version__,
        "jax_version": jax.__version__,
        "versions": package_versions(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "backend": jax.default_backend(),
        "config": config.to_dict(),
    }


def write_config(out: str | Path, config: TrainConfig) -> None:
    """DIR/config.json: the resolved config and the versions it ran with (replaced atomically)."""
    write_text_atomic(Path(out) / CONFIG, json.dumps(run_metadata(config), indent=2) + "\n")


def read_metadata(path: str | Path) -> dict[str, Any]:
    """config.json as stored (its "config" an object); RunDirError if it cannot be read."""
    path = Path(path)
    meta = read_json(path / CONFIG, _where(path), RunDirError)
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise RunDirError(f'{_where(path)}: {CONFIG} has no "config" object')
    return meta


def read_config(path: str | Path) -> TrainConfig:
    """The run's config (`TrainConfig.from_dict` of its "config"); RunDirError if unusable."""
    try:
        return TrainConfig.from_dict(read_metadata(path)["config"])
    except RunDirError:
        raise
    except ValueError as exc:  # a ConfigError too
        raise RunDirError(f"{_where(Path(path))}: {CONFIG} holds an invalid config ({exc})") from None


# ---------------------------------------------------------------------------------- lock
@contextlib.contextmanager
def locked(path: str | Path, create: bool = True) -> Iterator[Path]:
    """Hold the run directory's lock (an exclusive `flock` of DIR/.lock) for the `with` block.

    RunDirError, naming the directory, if another training holds it. The lock is the kernel's:
    it goes with the process that holds it, so a run killed by any means leaves nothing that
    blocks a resume (the .lock file stays; only a held lock counts). `create` makes DIR first;
    without it a missing DIR is not locked (there is nothing to protect, and the caller's read
    of it fails with its own message).
    """
    path = Path(path)
    if not path.is_dir():
        if not create:
            yield path
            return
        problem = writable_dir_problem(path, "run directory")
        if problem:
            raise RunDirError(problem)
    try:
        fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise RunDirError(f"cannot create the lock file of run directory {str(path)!r}: {exc.strerror}") from None
    try:
        lock_problem = None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            by = f" (process {holder})" if holder.isdigit() else ""
            raise RunDirError(
                f"run directory {str(path)!r} is in use by another training{by}; wait for it to end, "
                "or stop it (it checkpoints and exits on SIGTERM) and resume"
            ) from None
        except OSError as exc:  # a filesystem without flock (some NFS mounts): train unlocked, and say so
            lock_problem = os_reason(exc)
        if lock_problem is not None:
            warnings.warn(
                f"cannot lock run directory {str(path)!r} ({lock_problem}): nothing stops a second "
                "training from using it at the same time",
                RuntimeWarning,
                stacklevel=3,
            )
        else:
            with contextlib.suppress(OSError):  # who holds it, for the message above: informative only
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock


# ---------------------------------------------------------------------------------- metrics.jsonl
def read_metrics(path: str | Path, upto: int | None = None) -> list[dict[str, Any]]:
    """The rows of DIR/metrics.jsonl under the crash rules above; with `upto`, those up to that iteration.

    RunDirError if the file cannot be read or a line before the end (and before `upto`) is damaged.
    """
    path = Path(path)
    try:
        lines = (path / METRICS).read_text().splitlines()
    except OSError as exc:
        raise RunDirError(f"{_where(path)}: cannot read {METRICS} ({exc.strerror})") from None
    rows: list[dict[str, Any]] = []
    for number, line in enumerate(lines, 1):
        if upto is not None and rows and rows[-1]["iteration"] >= upto:
            break  # what follows is past `upto`: dropped, so its state does not matter
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break  # a last line cut by a crash: the rows before it stand
            raise RunDirError(f"{_where(path)}: {METRICS} line {number} is not valid JSON") from None
        if not isinstance(row, dict) or not isinstance(row.get("iteration"), int):
            raise RunDirError(f'{_where(path)}: {METRICS} line {number} has no integer "iteration"')
        if upto is not None and row["iteration"] > upto:
            break
        rows.append(row)
    return rows


def _lines(rows: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(row) + "\n" for row in rows)


def start_metrics(out: str | Path) -> None:
    """An empty DIR/metrics.jsonl for a new run."""
    (Path(out) / METRICS).write_text("")


def append_metrics(out: str | Path, rows: list[dict[str, Any]]) -> None:
    """Append `rows`, in one write that is closed (so flushed) before returning.

    RunDirError naming the file and the reason (a full disk, say) if it cannot be written: a
    partly written last line is cut, which the crash rules above read as the end of the rows.
    """
    try:
        with open(Path(out) / METRICS, "a") as file:
            file.write(_lines(rows))
    except OSError as exc:
        raise RunDirError(f"cannot append to {str(Path(out) / METRICS)!r}: {os_reason(exc)}") from None


def os_reason(exc: OSError) -> str:
    """An OSError's reason in a message: 'no space left on device', 'permission denied', ..."""
    return (exc.strerror or str(exc)).lower()


def metrics_for_resume(out: str | Path, iteration: int, cut: bool = True) -> list[dict[str, Any]]:
    """The rows up to a resume's checkpoint `iteration`, the file cut back to them (atomically)
    unless `cut=False` (a process that only reads: not process 0 of a multi-process run).

    RunDirError unless there is exactly one row per iteration up to it.
    """
    out = Path(out)
    kept = read_metrics(out, upto=iteration) if (out / METRICS).exists() else []
    if len(kept) != iteration:
        raise RunDirError(f"{METRICS} in {str(out)!r} has {len(kept)} rows for a checkpoint at iteration {iteration}")
    if cut:
        write_text_atomic(out / METRICS, _lines(kept))
    return kept


# ---------------------------------------------------------------------------------- checkpoints
def step_name(iteration: int) -> str:
    """The checkpoint folder name of `iteration`: `step_000100`."""
    return f"{STEP_PREFIX}{iteration:06d}"


def checkpoints_dir(path: str | Path) -> Path:
    """A run directory's `checkpoints/` folder."""
    return Path(path) / CHECKPOINTS


def set_latest(path: str | Path, step: str) -> None:
    """Point `checkpoints/latest` at the checkpoint directory `step`, atomically and durably."""
    write_bytes_atomic(checkpoints_dir(path) / LATEST, step.encode(), sync_dir=True)


def available(path: str | Path) -> list[int]:
    """Iterations of the complete checkpoints in a run directory, oldest first."""
    steps = []
    for p in checkpoints_dir(path).glob(STEP_PREFIX + "*"):
        if all((p / name).is_file() for name in CHECKPOINT_FILES):
            with contextlib.suppress(ValueError):  # a stray step_<not a number>
                steps.append(int(p.name[len(STEP_PREFIX) :]))
    return sorted(steps)


def has_checkpoint(path: str | Path) -> bool:
    """Whether the run has a `latest` pointer."""
    return (checkpoints_dir(path) / LATEST).is_file()


def _latest_dir(path: Path) -> Path:
    """The checkpoint directory `latest` points to; CheckpointError if there is none."""
    root = checkpoints_dir(path)
    pointer = root / LATEST
    if not pointer.is_file():
        raise CheckpointError(f"no checkpoint in {str(path)!r} (missing {CHECKPOINTS}/{LATEST})")
    name = pointer.read_text().strip()
    if not name.startswith(STEP_PREFIX) or "/" in name or not (root / name).is_dir():
        raise CheckpointError(f"{CHECKPOINTS}/{LATEST} in {str(path)!r} points to a missing checkpoint {name!r}")
    return root / name


def step_dir(path: str | Path, iteration: int) -> Path:
    """The checkpoint directory of `iteration` (not checked: where a checkpoint is written)."""
    return checkpoints_dir(path) / step_name(iteration)


def checkpoint_dir(path: str | Path, iteration: int | None = None) -> Path:
    """The run's latest checkpoint, or that of `iteration`: the one lookup of a checkpoint to read.

    CheckpointError if `path` is not a directory, if it has no `latest`, or (naming those there
    are) if it has no checkpoint of `iteration`.
    """
    path = Path(path)
    if not path.is_dir():
        what = "is not a directory" if path.exists() else "does not exist"
        raise CheckpointError(f"run directory {str(path)!r} {what}")
    if iteration is None:
        return _latest_dir(path)
    step = step_dir(path, int(iteration))
    if not (step / CHECKPOINT_FILES[0]).is_file():
        have = ", ".join(map(str, available(path))) or "none"
        raise CheckpointError(f"{str(path)!r} has no checkpoint at iteration {iteration} (available: {have})")
    return step


def reached(path: str | Path) -> int | None:
    """The iteration of the run's newest complete checkpoint, None without one."""
    steps = available(path)
    return steps[-1] if steps else None


# a checkpoint's files are written through this name (the fault tests replace it to crash or slow a write)
write_file = write_bytes_synced


def write_checkpoint(path: str | Path, iteration: int, files: Mapping[str, bytes], keep: int = 3) -> Path:
    """Publish the checkpoint of `iteration` (`files`: name -> contents, CHECKPOINT_FILES) in run
    directory `path`: written atomically, then `latest` pointed at it; the newest `keep` are kept.

    A re-run of the same iteration (after a resume) replaces its checkpoint whole. RunDirError,
    naming the directory and the reason ("no space left on device"), if it cannot be written;
    `latest` and the checkpoints there were before are then as they were. Returns the directory.
    """
    root = checkpoints_dir(path)
    root.mkdir(parents=True, exist_ok=True)
    final = step_dir(path, iteration)
    before = (root / LATEST).read_text().strip() if has_checkpoint(path) else None
    try:
        write_dir_atomic(final, files, write_file)
        try:
            set_latest(path, final.name)
        except OSError:
            if before != final.name:  # published nowhere: not left to be counted as a checkpoint
                shutil.rmtree(final, ignore_errors=True)
            raise
    except OSError as exc:  # a full disk, say: what was current stays current
        kept = f"the previous checkpoint ({before}) stays current" if before else "there is no checkpoint yet"
        raise RunDirError(
            f"cannot write the checkpoint of iteration {iteration} in {str(root)!r}: {os_reason(exc)}; {kept}"
        ) from None
    for old in sorted(p for p in root.glob(STEP_PREFIX + "*") if p.is_dir())[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


# ---------------------------------------------------------------------------------- seeds
def seed_dir(out_dir: str | Path, seed: int) -> Path:
    """The run directory of `seed` in a multi-seed run."""
    return Path(out_dir) / f"{SEED_PREFIX}{seed}"


def seeds(out_dir: str | Path) -> list[int] | None:
    """The seeds of a multi-seed run directory (its seed_<s>/ directories), sorted; None for a
    single run (no seed_<s>/ directories, or checkpoints of its own).

    RunDirError if a seed directory's name is not seed_<integer>.
    """
    out = Path(out_dir)
    found = sorted(p.name for p in out.glob(SEED_PREFIX + "*") if p.is_dir())
    if not found or checkpoints_dir(out).exists():
        return None
    numbers, bad = [], []
    for name in found:
        try:
            numbers.append(int(name[len(SEED_PREFIX) :]))
        except ValueError:
            bad.append(name)
    if bad:
        raise RunDirError(
            f"{str(out)!r} holds seed directories with bad names: {', '.join(bad)} (expected {SEED_PREFIX}<integer>)"
        )
    return sorted(numbers)


def align_seeds(out_dir: str | Path, seed_list: list[int]) -> int:
    """Point every seed's `latest` at their newest common checkpoint; returns its iteration.

    Seeds resume together, so each must resume from the same iteration; RunDirError if none is common.
    """
    dirs = [seed_dir(out_dir, s) for s in seed_list]
    common = set.intersection(*(set(available(d)) for d in dirs)) if dirs else set()
    if not common:
        raise RunDirError(f"no checkpoint iteration common to all seeds under {str(out_dir)!r}")
    for d in dirs:
        set_latest(d, step_name(max(common)))
    return max(common)


# ---------------------------------------------------------------------------------- a training's hold
class RunDir:
    """The run directory of one training: its one check, its lock, its files and its resume.

    One run is DIR itself; a multi-seed run (`seeds`) is a parent DIR with one ordinary run
    directory DIR/seed_<s>/ per seed (entry i of the training is `dirs[i]`). A new run (not
    `resume`) refuses a DIR that holds a run unless `force`; a resumed one continues from the
    latest checkpoint (every seed from their newest common one).
    """

    def __init__(self, path: str | Path, seeds: list[int] | None = None, *, force: bool = False, resume: bool = False):
        if seeds is not None and (not seeds or len(set(seeds)) != len(seeds)):
            raise RunDirError(f"seeds must be distinct and at least one, got {seeds}")
        self.path = Path(path)
        self.seeds = None if seeds is None else [int(s) for s in seeds]
        self.force, self.resume = force, resume
        self.writer = True  # False in the processes of a multi-process run that only read

    @classmethod
    def existing(cls, path: str | Path) -> RunDir:
        """The run in `path` to resume: a single run, or a multi-seed one (its seed_<s>/ directories)."""
        return cls(path, seeds(path), resume=True)

    @property
    def dirs(self) -> list[Path]:
        """The run directory of each entry of the training: DIR, or DIR/seed_<s>/ per seed."""
        return [self.path] if self.seeds is None else [seed_dir(self.path, s) for s in self.seeds]

    @contextlib.contextmanager
    def held(self, writer: bool = True) -> Iterator[RunDir]:
        """The `with` block holding every run directory: a new run's checked (`prepare`), then
        each locked (`locked`); a resumed multi-seed run's seeds aligned (`align_seeds`).

        `writer=False` (a process of a multi-process run other than process 0) touches nothing.
        """
        self.writer = writer
        with contextlib.ExitStack() as stack:
            if writer:
                for path in self.dirs:
                    if not self.resume:
                        prepare(path, self.force)
                    stack.enter_context(locked(path, create=not self.resume))
                if self.resume and self.seeds is not None:  # every seed resumes from the same iteration
                    align_seeds(self.path, self.seeds)
            yield self

    def start(self, configs: list[TrainConfig]) -> None:
        """A new run: each entry's config.json and an empty metrics.jsonl (the writer only)."""
        if self.writer:
            for path, config in zip(self.dirs, configs, strict=True):
                write_config(path, config)
                start_metrics(path)

    def checkpoint_to_resume(self, index: int) -> Path:
        """The checkpoint entry `index` resumes from (RunDirError for a new run)."""
        if not self.resume:
            raise RunDirError(f"{str(self.path)!r} is a new run: there is nothing to resume")
        return checkpoint_dir(self.dirs[index])

    def resumed_metrics(self, index: int, config: TrainConfig, iteration: int) -> list[dict[str, Any]]:
        """Entry `index`'s rows up to its checkpoint `iteration`, the file cut back to them, and its
        config.json rewritten with `config` (overrides given on resume are recorded); the writer only
        changes files."""
        path = self.dirs[index]
        kept = metrics_for_resume(path, iteration, cut=self.writer)
        if self.writer:
            write_config(path, config)
        return kept

    def append_metrics(self, index: int, rows: list[dict[str, Any]]) -> None:
        """Append `rows` to entry `index`'s metrics.jsonl (the writer only)."""
        if self.writer:
            append_metrics(self.dirs[index], rows)

    def save_checkpoint(self, index: int, iteration: int, files: Mapping[str, bytes], keep: int = 3) -> Path | None:
        """Publish entry `index`'s checkpoint of `iteration` (`write_checkpoint`; the writer only):
        its directory, None in a process that only reads."""
        if not self.writer:
            return None
        return write_checkpoint(self.dirs[index], iteration, files, keep)
