"""Small filesystem helpers shared by the commands that write files and directories."""

from __future__ import annotations

import os
from pathlib import Path


def write_text_atomic(path: Path, text: str) -> None:
    """Write `text` to a temporary file beside `path`, fsync it, then rename it over `path`:
    a reader sees the old file or the new one, never a part."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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
