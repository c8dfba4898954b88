"""Safe, atomic files of named arrays: msgpack + raw bytes, never pickle.

File layout (version 2, streamed so that a multi-GB replay buffer is written and read with
about one copy of it in memory, array by array)::

    b"DSACTv2\n"                        8-byte magic
    uint64 little-endian H              header length
    H bytes of msgpack                  {"format": "dsact", "version": 2, "meta": {...},
                                         "arrays": [[name, dtype, shape, nbytes], ...]}
    the arrays' bytes, in header order  (C order, little-endian as numpy writes them)
    32 bytes                            sha256 of everything before it

Loading checks the magic, the exact file size the header implies (a truncated file is named
as such), the checksum, every dtype against an allow list and every shape against its byte
count; a bad file raises :class:`FileFormatError` that names the file and the problem.
Nothing in the file can run code. Version 1 files (one msgpack map with a sha256 and the
payload) are still read (:mod:`dsact.runs.migrate`).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping

import jax
import msgpack
import numpy as np

from ..errors import FileFormatError
from .migrate import leaf_from_stacked, read_v1_file


FORMAT = "dsact"
VERSION = 2  # the version this module writes; version 1 files are read by dsact.runs.migrate
_ALLOWED_DTYPES = {"float32", "float64", "int32", "int64", "uint32", "uint8", "bool", "float16"}


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike):
    """A binary file handle on a temp file beside ``path``; on a clean exit it is flushed,
    fsynced and renamed over ``path`` (readers see the old file or the new one, never half
    of one); on an error the temp file is removed."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file 0600; results get the mode any new file of the user's gets.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _umask() -> int:
    """The process's umask, read without changing it where Linux allows (no race with other
    threads creating files), else by the set-and-restore idiom."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_file`)."""
    with atomic_file(path) as f:
        f.write(data)


MAGIC = b"DSACTv2\n"
_CHUNK = 64 << 20  # hash and write big arrays in 64 MB pieces


def _check_name_and_array(name, value) -> np.ndarray:
    a = np.asarray(value)  # (np.ascontiguousarray would turn 0-d arrays into 1-d)
    if a.dtype.name not in _ALLOWED_DTYPES:
        raise TypeError(f"array {name!r} has unsupported dtype {a.dtype}")
    return a


def save_arrays(path, arrays: Mapping[str, Any], meta: Mapping[str, Any] | None = None,
                _die_after_bytes: int | None = None) -> int:
    """Save named arrays (+ JSON-like ``meta``) atomically; returns the file size in bytes.

    Streamed: each array is hashed and written in place, never copied into one payload.
    ``_die_after_bytes`` (tests only) kills the process like ``kill -9`` once that many bytes
    of the temp file are written."""
    path = Path(path)
    items = [(name, _check_name_and_array(name, v)) for name, v in arrays.items()]
    header = msgpack.packb({
        "format": FORMAT, "version": VERSION, "meta": dict(meta or {}),
        "arrays": [[name, a.dtype.name, list(a.shape), int(a.nbytes)] for name, a in items],
    }, use_bin_type=True)
    digest, written = hashlib.sha256(), 0
    with atomic_file(path) as f:
        def put(data) -> None:
            nonlocal written
            mv = memoryview(data).cast("B")
            for start in range(0, len(mv), _CHUNK):
                piece = mv[start:start + _CHUNK]
                if _die_after_bytes is not None and written + len(piece) > _die_after_bytes:
                    f.write(piece[: max(0, _die_after_bytes - written)])
                    f.flush()
                    os.fsync(f.fileno())
                    os._exit(137)
                digest.update(piece)
                f.write(piece)
                written += len(piece)

        put(MAGIC)
        put(len(header).to_bytes(8, "little"))
        put(header)
        for _, a in items:
            if a.nbytes:
                put(np.ascontiguousarray(a).reshape(-1).view(np.uint8))
        f.write(digest.digest())
        written += 32
    return written


def _fsync_dir(folder: Path) -> None:
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def load_arrays(path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Inverse of :func:`save_arrays`: ``(arrays, meta)``; raises :class:`FileFormatError`."""
    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise FileFormatError(f"{path}: file not found") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc.strerror})") from None
    with f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if path.suffix.lower() == ".onnx" or head[:1] == b"\x08":  # ONNX: ir_version first
                raise FileFormatError(
                    f"{path}: an ONNX model (as `dsact export --format onnx` writes), not a"
                    " dsact file: run it with onnxruntime; dsact's commands take the policy it"
                    " was exported from (a run directory, a policy_*.msgpack, a checkpoint) or"
                    " an .npz export")
            f.seek(0)
            return read_v1_file(path, f.read(), FORMAT, _ALLOWED_DTYPES)
        return _load_v2(path, f)


def read_meta(path) -> dict[str, Any]:
    """The ``meta`` of a version-2 file from its header alone (no arrays read, no checksum
    verified: use :func:`load_arrays` to trust the contents)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return load_arrays(path)[1]
            n = int.from_bytes(f.read(8), "little")
            header = msgpack.unpackb(f.read(n), raw=False, strict_map_key=True)
        return dict(header["meta"])
    except FileFormatError:
        raise
    except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
        raise FileFormatError(f"{path}: unreadable dsact header ({type(exc).__name__})") from None


def _load_v2(path: Path, f) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    size = os.fstat(f.fileno()).st_size
    digest = hashlib.sha256(MAGIC)
    raw_len = f.read(8)
    n_header = int.from_bytes(raw_len, "little") if len(raw_len) == 8 else -1
    if n_header < 0 or len(MAGIC) + 8 + n_header + 32 > size:
        raise FileFormatError(f"{path}: truncated dsact file ({size} bytes, header says more)")
    header_bytes = f.read(n_header)
    digest.update(raw_len)
    digest.update(header_bytes)
    try:
        header = msgpack.unpackb(header_bytes, raw=False, strict_map_key=True)
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise FileFormatError(f"{path}: not a dsact file (missing the dsact format marker)")
        if header.get("version") != 2:
            raise FileFormatError(f"{path}: unsupported dsact file version {header.get('version')!r}")
        specs = []
        for name, dtype, shape, nbytes in header["arrays"]:
            if dtype not in _ALLOWED_DTYPES:
                raise FileFormatError(f"{path}: array {name!r} has disallowed dtype {dtype!r}")
            shape = tuple(int(s) for s in shape)
            if int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize != int(nbytes):
                raise FileFormatError(f"{path}: array {name!r} has {nbytes} bytes for shape {shape}")
            specs.append((str(name), np.dtype(dtype), shape, int(nbytes)))
        meta = header["meta"]
    except FileFormatError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: malformed dsact header ({type(exc).__name__}); the file"
                              " is corrupted or of another format") from None
    expected = len(MAGIC) + 8 + n_header + sum(s[3] for s in specs) + 32
    if size != expected:
        what = "truncated" if size < expected else "has trailing bytes"
        raise FileFormatError(f"{path}: {what} ({size} bytes, expected {expected})")
    arrays = {}
    for name, dtype, shape, nbytes in specs:
        a = np.empty(shape, dtype)
        buf = a.reshape(-1).view(np.uint8)
        for start in range(0, nbytes, _CHUNK):
            piece = buf[start:start + _CHUNK]
            if f.readinto(piece) != len(piece):
                raise FileFormatError(f"{path}: truncated while reading array {name!r}")
            digest.update(piece)
        arrays[name] = a
    if f.read(32) != digest.digest():
        raise FileFormatError(f"{path}: checksum mismatch; the file is corrupted or was modified")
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
        a = arrays[name] if name in arrays else leaf_from_stacked(arrays, prefix, p, _path_name)
        if a is None:
            raise FileFormatError(f"{source}: missing array {name!r}")
        # an array or a jax.ShapeDtypeStruct (jax.eval_shape's template: no values needed)
        shape, dtype = ((tuple(ref.shape), np.dtype(ref.dtype)) if hasattr(ref, "dtype")
                        else (np.shape(ref), np.asarray(ref).dtype))
        if a.shape != shape or a.dtype != dtype:
            raise FileFormatError(
                f"{source}: array {name!r} is {a.dtype}{list(a.shape)}, expected"
                f" {dtype}{list(shape)} (saved with another config?)"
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
