"""Small filesystem checks shared by the commands that write directories."""

from __future__ import annotations

from pathlib import Path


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
