"""Checkpoints of the full training state: arrays in .npz, everything else in JSON.

Layout of a run directory's `checkpoints/` (its names and lookup are norml.run_dir's):
    step_000010/arrays.npz   every leaf of TrainState (params, Adam state, RNG key data), by path
    step_000010/meta.json    iteration, config, package version, leaf shapes/dtypes, sha256 of arrays
    latest                   the name of the newest complete checkpoint (replaced atomically)

A checkpoint directory is written under a temporary name, flushed, then renamed, and only then
does `latest` move: a crash at any moment leaves the previous checkpoint intact and current, and
so does a failed write (a full disk), which `save` reports as a RunDirError.
Reading never unpickles (`allow_pickle=False`) and checks the hash, the version, the env, the
algorithm and every leaf's path, shape and dtype against the state the config builds.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

import norml
from norml.config import TrainConfig
from norml.fsutil import write_bytes_synced, write_dir_atomic
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.run_dir import (
    LATEST,
    STEP_PREFIX,
    CheckpointError,
    RunDirError,
    checkpoints_dir,
    has_checkpoint,
    os_reason,
    set_latest,
    step_dir,
)

__all__ = [
    "FORMAT_VERSION",
    "config_of",
    "decode_tree",
    "encode_tree",
    "load",
    "read_meta",
    "save",
]

FORMAT_VERSION = 1


def _leaf_name(path) -> str:
    return jax.tree_util.keystr(path)


def encode_tree(tree) -> tuple[bytes, dict[str, Any]]:
    """An .npz payload of every leaf (named by its pytree path) and its hash/shape record."""
    leaves = jax.tree_util.tree_flatten_with_path(jax.device_get(tree))[0]
    arrays: dict[str, Any] = {_leaf_name(path): np.asarray(leaf) for path, leaf in leaves}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    payload = buffer.getvalue()
    record = {
        "arrays_sha256": hashlib.sha256(payload).hexdigest(),
        "leaves": {name: [list(a.shape), str(a.dtype)] for name, a in arrays.items()},
    }
    return payload, record


def decode_tree(payload: bytes, sha256: str | None, template, where: str, error: type[Exception] | None = None):
    """The pytree shaped like `template` from an `encode_tree` payload, after checking everything.

    Refuses (raising `error`, CheckpointError by default) a payload whose hash differs, that is
    not a plain array archive (never unpickles), or whose arrays do not match the template's
    paths, shapes and dtypes.
    """
    error = error or CheckpointError
    if hashlib.sha256(payload).hexdigest() != sha256:
        raise error(f"{where} is corrupted or was modified: its arrays do not match their hash")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except Exception as exc:  # a damaged zip, or an object array that would need pickle
        raise error(f"{where}: the array file is not a plain array archive ({exc})") from None
    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for path, spec in paths:
        name = _leaf_name(path)
        if name not in arrays:
            raise error(f"{where} lacks {name}: it was written by an incompatible config")
        array = arrays.pop(name)
        if array.shape != spec.shape or array.dtype != spec.dtype:
            raise error(
                f"{where}: {name} is {array.dtype}{list(array.shape)}, expected {spec.dtype}{list(spec.shape)} "
                "(incompatible config or damaged file)"
            )
        leaves.append(array)
    if arrays:
        raise error(f"{where} has unexpected arrays: {', '.join(sorted(arrays))}")
    return jax.tree_util.tree_unflatten(treedef, leaves)


# a checkpoint's files are written through this name (the fault tests replace it to crash or slow a save)
write_file = write_bytes_synced


def save(run_dir: str | Path, state: TrainState, config: TrainConfig, keep: int = 3) -> Path:
    """Write the checkpoint of `state` atomically and point `latest` at it; keep the newest `keep`.

    RunDirError, naming the directory and the reason ("no space left on device"), if it cannot
    be written; `latest` and the checkpoints there were before are then as they were.
    """
    root = checkpoints_dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    iteration = int(state.iteration)
    # hyperparams are the config's (in meta.json), not state to restore: stored as a tree without leaves
    stored = state._replace(key=jax.random.key_data(state.key), hyperparams={})  # type: ignore[arg-type]
    payload, record = encode_tree(stored)
    meta = {
        "format_version": FORMAT_VERSION,
        "norml_version": norml.__version__,
        "iteration": iteration,
        "config": config.to_dict(),
        **record,
    }
    final = step_dir(run_dir, iteration)
    before = (root / LATEST).read_text().strip() if has_checkpoint(run_dir) else None
    try:
        # a re-run of the same step (after a resume) replaces it whole
        write_dir_atomic(final, {"arrays.npz": payload, "meta.json": json.dumps(meta, indent=1).encode()}, write_file)
        try:
            set_latest(run_dir, final.name)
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


def read_meta(checkpoint: Path) -> dict[str, Any]:
    """The meta.json dict of checkpoint directory `checkpoint`; CheckpointError when it is
    unreadable or of another format version."""
    try:
        meta = json.loads((checkpoint / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r}: unreadable meta.json ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(checkpoint)!r} has format "
            f"{meta.get('format_version') if isinstance(meta, dict) else None!r}; "
            f"this norml reads format {FORMAT_VERSION}"
        )
    return meta


def config_of(meta: dict[str, Any]) -> TrainConfig:
    """The TrainConfig in checkpoint metadata `meta`; CheckpointError when it is missing or invalid."""
    try:
        return TrainConfig.from_dict(meta["config"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint config is not valid: {exc}") from None


def load(checkpoint: str | Path, config: TrainConfig | None = None) -> tuple[TrainState, TrainConfig]:
    """Restore a TrainState from a checkpoint directory, refusing anything that does not match."""
    checkpoint = Path(checkpoint)
    meta = read_meta(checkpoint)
    stored = config_of(meta)
    if config is not None:
        for key in ("env", "algo"):
            if getattr(stored, key) != getattr(config, key):
                raise CheckpointError(
                    f"checkpoint {str(checkpoint)!r} is for {key} {getattr(stored, key)!r}, "
                    f"not {getattr(config, key)!r}"
                )
    config = config or stored
    try:
        payload = (checkpoint / "arrays.npz").read_bytes()
    except OSError as exc:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r}: cannot read arrays.npz ({exc.strerror})") from None
    learner, hyper = MetaLearner.from_config(config), Hyperparams.from_config(config)
    template = jax.eval_shape(learner.init, jax.random.key(0), hyper)
    template = template._replace(key=jax.eval_shape(jax.random.key_data, template.key), hyperparams={})
    state = decode_tree(payload, meta.get("arrays_sha256"), template, f"checkpoint {str(checkpoint)!r}")
    state = state._replace(key=jax.random.wrap_key_data(state.key), hyperparams=hyper)
    if int(state.iteration) != meta.get("iteration"):
        raise CheckpointError(f"checkpoint {str(checkpoint)!r}: iteration in meta.json and arrays disagree")
    return jax.device_put(state), config
