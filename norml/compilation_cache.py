"""JAX's persistent compilation cache: a second run of the same program loads it instead of
compiling it again (3.5-5.5 s per training program on a 2-core CPU).

The `norml` command turns it on before anything compiles, in `$NORML_CACHE_DIR` or else
`$XDG_CACHE_HOME/norml/jax` (default `~/.cache/norml/jax`). `NORML_COMPILATION_CACHE=off` (or
`0`, `false`, `no`) turns it off. JAX does not cache programs that call back into Python, so the
half cheetah's CPU simulator (`mujoco.batch` in a callback) compiles every time.
"""

from __future__ import annotations

import os
from pathlib import Path

SWITCH = "NORML_COMPILATION_CACHE"
DIRECTORY = "NORML_CACHE_DIR"
_OFF = {"0", "off", "false", "no"}


def cache_dir() -> Path | None:
    """Where the cache lives, or None when the switch turns it off."""
    if os.environ.get(SWITCH, "").strip().lower() in _OFF:
        return None
    if os.environ.get(DIRECTORY):
        return Path(os.environ[DIRECTORY])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "norml" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at `cache_dir()`; returns it (None: off).

    A directory that cannot be created leaves the cache off: a cache must never stop a run.
    """
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    return path
