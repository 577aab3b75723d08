"""The bytes of a checkpoint of the full training state: arrays in .npz, everything else in JSON.

The files of one checkpoint directory `checkpoints/step_000010/`:
    arrays.npz   every leaf of TrainState (params, Adam state, RNG key data), by path
    meta.json    iteration, config, package version, leaf shapes/dtypes, sha256 of arrays

`encode_checkpoint` gives their contents; norml.run_dir owns the directory: its names, the
atomic write that publishes it and moves `latest` (`write_checkpoint`, `RunDir.save_checkpoint`)
and the lookup of the one to read (`checkpoint_dir`).
Reading never unpickles (`allow_pickle=False`) and checks the hash, the version, the env, the
algorithm and every leaf's path, shape and dtype against the state the config builds.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

import norml
from norml.config import TrainConfig
from norml.learner import Hyperparams, MetaLearner, TrainState
from norml.run_dir import CheckpointError

__all__ = [
    "FORMAT_VERSION",
    "config_of",
    "decode_tree",
    "encode_checkpoint",
    "encode_tree",
    "load",
    "read_meta",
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


def encode_checkpoint(state: TrainState, config: TrainConfig) -> dict[str, bytes]:
    """The files of the checkpoint of `state` (name -> contents: arrays.npz and meta.json), for
    norml.run_dir.write_checkpoint to publish."""
    # hyperparams are the config's (in meta.json), not state to restore: stored as a tree without leaves
    stored = state._replace(key=jax.random.key_data(state.key), hyperparams={})  # type: ignore[arg-type]
    payload, record = encode_tree(stored)
    meta = {
        "format_version": FORMAT_VERSION,
        "norml_version": norml.__version__,
        "iteration": int(state.iteration),
        "config": config.to_dict(),
        **record,
    }
    return {"arrays.npz": payload, "meta.json": json.dumps(meta, indent=1).encode()}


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
