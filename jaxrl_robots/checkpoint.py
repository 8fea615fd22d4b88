"""Atomic save and load of pytrees (a whole `TrainState`, or just a policy's params).

A checkpoint is one `.npz` file: every leaf as an array, plus a JSON header with the format
version, the tree structure and each leaf's shape and dtype. Writes go to a temporary file in the
same folder, are flushed to disk and then renamed over the old file (and the folder flushed), so a
kill mid-write leaves the previous checkpoint intact, and a failed write (no space left) leaves no
temporary file. Loading checks the file against a template tree (from
`jax.eval_shape` of the init) and refuses, with `CheckpointError`, anything that does not match.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

FORMAT = "jaxrl-robots-checkpoint-1"
_HEADER = "__header__"


class CheckpointError(RuntimeError):
    """The checkpoint file is missing, corrupt, or does not fit the run that loads it."""


def _is_key(x: Any) -> bool:
    return jnp.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key)


def _dtype_name(x: Any) -> str:
    # Keys are stored as their raw data; the name records the key implementation too.
    return str(x.dtype) if _is_key(x) else str(np.dtype(x.dtype))  # keys: e.g. "key<fry>"


def _describe(tree: Any) -> tuple[str, list[dict]]:
    leaves, treedef = jax.tree.flatten(tree)
    specs = [{"shape": list(np.shape(x)), "dtype": _dtype_name(x)} for x in leaves]
    return str(treedef), specs


def save(path: str | Path, tree: Any, meta: dict | None = None) -> None:
    """Write `tree` (any pytree of arrays, typed PRNG keys included) to `path` atomically."""
    path = Path(path)
    structure, specs = _describe(tree)
    leaves = jax.tree.leaves(tree)
    arrays = {f"leaf_{i}": np.asarray(jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves)}
    header = {"format": FORMAT, "structure": structure, "leaves": specs, "meta": meta or {}}
    arrays[_HEADER] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a failed write (no space, say) leaves no partial file
    fsync_dir(path.parent)


def fsync_dir(path: str | Path) -> None:
    """Flush a directory's entries to disk, so that a rename into it survives a power cut."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_meta(path: str | Path) -> dict:
    """The `meta` dict saved with a checkpoint."""
    with _open(path) as data:
        return _read_header(data, path)["meta"]


def _open(path: str | Path):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        # numpy's own text suggests allow_pickle, which is no advice for a corrupt checkpoint.
        reason = str(err).split(" If you trust")[0].split(" Use allow_pickle")[0]
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or not a checkpoint ({reason})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy array loads without error
        raise CheckpointError(f"checkpoint {str(path)!r} is not a checkpoint (a single array, not an .npz archive)")
    return data


def _read_header(data, path) -> dict:
    try:
        header = json.loads(bytes(data[_HEADER]).decode())
    except (KeyError, ValueError, zipfile.BadZipFile, OSError, EOFError) as err:
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or has no header ({err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else None
        raise CheckpointError(f"checkpoint {str(path)!r} has format {found!r}, expected {FORMAT!r}")
    if not {"structure", "leaves", "meta"} <= header.keys():
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt: its header lacks structure, leaves or meta")
    return header


def load(path: str | Path, template: Any) -> Any:
    """Read a checkpoint into the structure of `template` (arrays or `jax.ShapeDtypeStruct`s)."""
    with _open(path) as data:
        return _load_leaves(data, path, template)


def _load_leaves(data, path, template: Any) -> Any:
    header = _read_header(data, path)
    structure, specs = _describe(template)
    if header["structure"] != structure or len(header["leaves"]) != len(specs):
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not fit this run: its tree structure differs "
            "(a different env, agent or replay setting?)"
        )
    for i, (saved, wanted) in enumerate(zip(header["leaves"], specs, strict=True)):
        if saved != wanted:
            raise CheckpointError(
                f"checkpoint {str(path)!r} does not fit this run: leaf {i} is {saved}, the run needs {wanted}"
            )
    leaves = []
    try:
        for i, (spec, wanted) in enumerate(zip(specs, jax.tree.leaves(template), strict=True)):
            x = data[f"leaf_{i}"]
            if spec["dtype"].startswith("key"):
                # The template's key implementation (no public accessor works on ShapeDtypeStructs);
                # a mismatch with the saved one is caught by the dtype check below.
                impl = getattr(wanted.dtype, "_impl", None)
                key = jax.random.wrap_key_data(jnp.asarray(x), impl=impl)
                stored_shape, stored_dtype = list(key.shape), spec["dtype"]
                leaves.append(key)
            else:
                stored_shape, stored_dtype = list(x.shape), str(x.dtype)
                leaves.append(jnp.asarray(x))
            if stored_shape != spec["shape"] or stored_dtype != spec["dtype"]:
                raise CheckpointError(
                    f"checkpoint {str(path)!r} is corrupt: leaf {i} holds {stored_shape} {stored_dtype}, "
                    f"its header says {spec['shape']} {spec['dtype']}"
                )
    except (KeyError, ValueError, TypeError, zipfile.BadZipFile, OSError, EOFError) as err:
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt ({err})") from None
    return jax.tree.unflatten(jax.tree.structure(template), leaves)
