"""Small filesystem helpers shared by the commands that write files and directories."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def write_bytes_synced(path: Path, data: bytes) -> None:
    """Write `data` to `path` and fsync it (a rename after it then publishes complete contents)."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def fsync_file(path: Path) -> None:
    """fsync a file written by someone else (a library's writer): its contents reach the disk."""
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    """fsync a directory: the renames and new entries in it survive a power loss."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data: bytes, sync_dir: bool = False) -> None:
    """Write `data` to a temporary file beside `path`, fsync it, then rename it over `path`:
    a reader sees the old file or the new one, never a part (a failed write removes its
    temporary file and leaves `path` as it was). `sync_dir` also fsyncs the
    directory, so that the rename itself is durable."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write_bytes_synced(tmp, data)
        os.replace(tmp, path)
    except BaseException:  # a full disk, say: no part of a file left behind, `path` untouched
        tmp.unlink(missing_ok=True)
        raise
    if sync_dir:
        fsync_dir(path.parent)


def write_text_atomic(path: Path, text: str, sync_dir: bool = False) -> None:
    """`write_bytes_atomic` of `text` in UTF-8."""
    write_bytes_atomic(path, text.encode("utf-8"), sync_dir)


def write_dir_atomic(
    path: Path, files: Mapping[str, bytes], write: Callable[[Path, bytes], None] = write_bytes_synced
) -> None:
    """Create the directory `path` holding `files` (name -> contents), or replace it whole.

    The files are written (with `write`) and fsynced in a temporary directory beside `path`,
    which is fsynced and renamed to `path`; an existing `path` is moved aside first and removed
    after. A crash leaves the old directory or the new one (or none, where there was none before),
    and at most a stray `.tmp-*` or `.old-*` directory beside it, which the next write removes.
    """
    path = Path(path)
    tmp = path.parent / f".tmp-{path.name}-{os.getpid()}"
    old = path.parent / f".old-{path.name}-{os.getpid()}"
    for stale in (tmp, old):
        if stale.exists():
            shutil.rmtree(stale)
    tmp.mkdir()
    try:
        for name, data in files.items():
            write(tmp / name, data)
        fsync_dir(tmp)
        if path.exists():
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
        fsync_dir(path.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def read_json(path: Path, where: str, error: type[Exception]) -> Any:
    """The JSON value in `path`; `error` naming `where` and the file if it cannot be read or parsed."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise error(f"{where}: cannot read {Path(path).name} ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise error(f"{where}: {Path(path).name} is not valid JSON ({exc})") from None


def writable_dir_problem(path: Path, label: str) -> str | None:
    """Create `path` if needed and probe it; the reason it cannot hold our files, or None."""
    if path.exists() and not path.is_dir():
        return f"{label} {str(path)!r} exists and is not a directory"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        return f"cannot write to {label} {str(path)!r}: {exc.strerror}"
    return None
