"""Safe, atomic files of named arrays: msgpack, never pickle.

File layout: msgpack map ``{"format": "dsact", "version": 1, "sha256": hex, "payload": bytes}``
where ``payload`` is itself msgpack of ``{"meta": {...json-like...}, "arrays": {name: {"dtype",
"shape", "data"}}}``. Loading checks the format, the checksum, every dtype against an allow
list and every shape against the byte count; a bad file raises :class:`FileFormatError` that
names the file and the problem. Nothing in the file can run code.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import jax
import msgpack
import numpy as np

FORMAT, VERSION = "dsact", 1
_ALLOWED_DTYPES = {"float32", "float64", "int32", "int64", "uint32", "uint8", "bool", "float16"}


class FileFormatError(ValueError):
    """A file that is not a valid dsact file (truncated, corrupted, tampered or foreign)."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write via a temp file in the same folder, fsync, then rename: readers see the old file
    or the new one, never half of one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def save_arrays(path, arrays: Mapping[str, Any], meta: Mapping[str, Any] | None = None) -> int:
    """Save named arrays (+ JSON-like ``meta``) atomically; returns the file size in bytes."""
    packed = {}
    for name, value in arrays.items():
        a = np.asarray(value)  # (np.ascontiguousarray would turn 0-d arrays into 1-d)
        if a.dtype.name not in _ALLOWED_DTYPES:
            raise TypeError(f"array {name!r} has unsupported dtype {a.dtype}")
        packed[name] = {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}
    payload = msgpack.packb({"meta": dict(meta or {}), "arrays": packed}, use_bin_type=True)
    blob = msgpack.packb({"format": FORMAT, "version": VERSION,
                          "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload},
                         use_bin_type=True)
    atomic_write_bytes(path, blob)
    return len(blob)


def load_arrays(path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Inverse of :func:`save_arrays`: ``(arrays, meta)``; raises :class:`FileFormatError`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileFormatError(f"{path}: file not found") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        outer = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for bad bytes
        raise FileFormatError(f"{path}: not a dsact file (unreadable: {type(exc).__name__}); it may"
                              " be truncated or of another format") from None
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        raise FileFormatError(f"{path}: not a dsact file (missing the dsact format marker)")
    if outer.get("version") != VERSION:
        raise FileFormatError(f"{path}: unsupported dsact file version {outer.get('version')!r}")
    payload = outer.get("payload")
    if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):
        raise FileFormatError(f"{path}: checksum mismatch; the file is corrupted or was modified")
    try:
        inner = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        arrays = {}
        for name, rec in inner["arrays"].items():
            dtype = rec["dtype"]
            if dtype not in _ALLOWED_DTYPES:
                raise FileFormatError(f"{path}: array {name!r} has disallowed dtype {dtype!r}")
            shape = tuple(int(s) for s in rec["shape"])
            a = np.frombuffer(rec["data"], dtype=np.dtype(dtype))
            if a.size != int(np.prod(shape, dtype=np.int64)):
                raise FileFormatError(f"{path}: array {name!r} has {a.size} values for shape {shape}")
            arrays[name] = a.reshape(shape)
        meta = inner["meta"]
    except FileFormatError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: malformed dsact payload ({type(exc).__name__})") from None
    return arrays, meta


# --- pytrees ----------------------------------------------------------------------------------

def flatten_pytree(tree, prefix: str = "") -> dict[str, np.ndarray]:
    """Leaves of ``tree`` keyed by their path, e.g. ``actor/0/w``."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {prefix + _path_name(p): np.asarray(v) for p, v in leaves}


def unflatten_like(template, arrays: Mapping[str, np.ndarray], prefix: str = "", source="file"):
    """Rebuild a pytree shaped like ``template`` from ``arrays``; every leaf must be present
    with the template's shape and dtype, else :class:`FileFormatError`."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for p, ref in leaves:
        name = prefix + _path_name(p)
        if name not in arrays:
            raise FileFormatError(f"{source}: missing array {name!r}")
        a, ref = arrays[name], np.asarray(ref)
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise FileFormatError(
                f"{source}: array {name!r} is {a.dtype}{list(a.shape)}, expected"
                f" {ref.dtype}{list(ref.shape)} (saved with another config?)"
            )
        out.append(a)
    return jax.tree_util.tree_unflatten(treedef, out)


def _path_name(path) -> str:
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)
