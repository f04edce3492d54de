"""Atomic pytree checkpoints as ``.npz``: leaves in order, plus a JSON header checked on load."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from jaxnav._files import atomic_write
from jaxnav.errors import JaxnavError


class CheckpointError(JaxnavError, ValueError):
    """A checkpoint that is missing, unreadable or does not match the expected structure."""


def save(path, tree, meta: dict | None = None) -> None:
    """Write ``tree`` to ``path`` atomically: a temporary file in the same folder, fsync, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    arrays = {f"leaf_{i:05d}": np.asarray(jax.device_get(leaf)) for i, leaf in enumerate(leaves)}
    header = {"treedef": str(treedef), "num_leaves": len(leaves), "meta": meta or {}}
    payload = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    atomic_write(path, lambda f: np.savez(f, __header__=payload, **arrays), binary=True)


def read_meta(path) -> dict:
    """The ``meta`` dict stored with a checkpoint."""
    return _open(Path(path))[0]["meta"]


def load(path, template):
    """Read a checkpoint into the structure of ``template`` (a pytree of arrays or ShapeDtypeStructs)."""
    path = Path(path)
    header, data = _open(path)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if header["num_leaves"] != len(leaves) or header["treedef"] != str(treedef):
        raise CheckpointError(f"{path}: checkpoint was written for a different configuration "
                              f"(structure does not match this run's state)")
    out = []
    for i, ref in enumerate(leaves):
        try:
            arr = data[f"leaf_{i:05d}"]
        except Exception as err:  # noqa: BLE001 - a bad CRC or a cut file shows only when a leaf is read
            raise CheckpointError(f"{path}: checkpoint is corrupt or truncated "
                                  f"({type(err).__name__} in leaf {i})") from None
        if tuple(arr.shape) != tuple(ref.shape) or arr.dtype != np.dtype(ref.dtype):
            raise CheckpointError(f"{path}: checkpoint leaf {i} has shape {arr.shape} {arr.dtype}, this run "
                                  f"expects {tuple(ref.shape)} {np.dtype(ref.dtype)} (another configuration?)")
        out.append(arr)
    return jax.tree_util.tree_unflatten(treedef, out), header["meta"]


def _open(path: Path):
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        data = np.load(path, allow_pickle=False)
        header = json.loads(bytes(data["__header__"]).decode())
    except Exception as err:  # noqa: BLE001 - any failure here means the file is unusable
        raise CheckpointError(f"{path}: checkpoint is corrupt or truncated ({type(err).__name__})") from None
    return header, data
