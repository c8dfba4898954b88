"""What earlier versions of dsact wrote, read as this version reads it. All migration is here:

* ``config.json`` of layout version 1, whose one algorithm section listed every family's
  fields (:func:`upgrade_algo_section` keeps those the run's algorithm reads);
* the boolean ``alpha_follows_reward_scale``, replaced by ``init_alpha_scaling``
  (:data:`OLD_ALPHA_SWITCH`, :data:`RENAMED_SETTINGS`);
* run sections from before ``bias_tail``, whose value-bias estimate was the truncated one
  (:func:`upgrade_run_section`);
* dsact files of format version 1: one msgpack map holding a payload and its SHA-256
  (:func:`read_v1_file`);
* twin critics stored as one tree stacked on a leading axis, now a tuple of trees
  (:func:`leaf_from_stacked`).

Each is tested with a file or section of the old form (tests/test_config.py,
tests/test_plumbing.py, tests/test_checkpoint.py). This module imports nothing of dsact but
its errors, so the modules that read files can all use it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Callable, Mapping

import msgpack
import numpy as np

from ..errors import FileFormatError

#: What the boolean ``alpha_follows_reward_scale`` meant, in ``init_alpha_scaling``'s terms.
OLD_ALPHA_SWITCH = {True: "follow", False: "fixed"}

#: Settings of earlier versions, and what says the same now.
RENAMED_SETTINGS = {
    "alpha_follows_reward_scale": f"init_alpha_scaling (True: {OLD_ALPHA_SWITCH[True]!r},"
                                  f" False: {OLD_ALPHA_SWITCH[False]!r}; the default is now"
                                  " 'down', see docs/benchmarks)",
}


def upgrade_algo_section(section: Any, version: int, own: set[str], known: set[str]) -> Any:
    """A config's algorithm section as the current fields read it. ``own``: the fields of
    the run's algorithm; ``known``: those of every algorithm. Version 1 listed every
    family's fields: the ones this algorithm does not read are dropped (they had no effect
    on it). A section without ``init_alpha_scaling`` is described as it ran: the old switch
    ``alpha_follows_reward_scale`` True started alpha at c * exp(init_log_alpha) ('follow'),
    False -- and files from before the switch -- at exp(init_log_alpha) ('fixed')."""
    if not isinstance(section, Mapping):
        return section  # the reader names the bad section
    section = dict(section)
    if version == 1:
        section = {k: v for k, v in section.items() if k in own or k not in known}
    if "init_alpha_scaling" in own and "init_alpha_scaling" not in section:
        old = section.pop("alpha_follows_reward_scale", False)
        section["init_alpha_scaling"] = OLD_ALPHA_SWITCH[old is True]
    return section


def upgrade_run_section(section: Any) -> Any:
    """A config's run section as the current fields read it: one without ``bias_tail`` was
    written before the estimator that completes returns past the time limit, so a run that
    estimated its value bias (``bias_every`` > 0) did it the truncated way, and a resumed run
    goes on with it; for the others the setting has no effect and keeps its default."""
    if not isinstance(section, Mapping) or "bias_tail" in section or not section.get("bias_every"):
        return section  # the reader names a bad section
    return {**section, "bias_tail": "truncated"}


def read_v1_file(path: Path, raw: bytes, fmt: str,
                 allowed_dtypes: set[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, meta)`` of a format-1 dsact file's bytes (``{"format", "version": 1,
    "payload", "sha256"}``, the payload a msgpack map of arrays and meta), with the same
    checks as today's format: marker, checksum, dtypes against ``allowed_dtypes``, sizes."""
    try:
        outer = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for bad bytes
        raise FileFormatError(f"{path}: not a dsact file (unreadable: {type(exc).__name__}); it may"
                              " be truncated or of another format") from None
    if not isinstance(outer, dict) or outer.get("format") != fmt:
        raise FileFormatError(f"{path}: not a dsact file (missing the dsact format marker)")
    if outer.get("version") != 1:
        raise FileFormatError(f"{path}: unsupported dsact file version {outer.get('version')!r}")
    payload = outer.get("payload")
    if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):
        raise FileFormatError(f"{path}: checksum mismatch; the file is corrupted or was modified")
    try:
        inner = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        arrays = {}
        for name, rec in inner["arrays"].items():
            dtype = rec["dtype"]
            if dtype not in allowed_dtypes:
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


def leaf_from_stacked(arrays: Mapping[str, np.ndarray], prefix: str, path,
                      path_name: Callable[[Any], str]) -> np.ndarray | None:
    """The leaf at pytree ``path`` (twin critics as a tuple: ``critic/1/0/w``) as the slice of
    a stacked ancestor (``critic/0/w`` of shape (2, in, out)), or None. ``path_name`` names
    a path as the file's keys do."""
    for j, k in enumerate(path):
        if isinstance(getattr(k, "idx", None), int):
            stacked = prefix + path_name(path[:j] + path[j + 1:])
            if stacked in arrays and arrays[stacked].ndim and arrays[stacked].shape[0] > k.idx:
                return arrays[stacked][k.idx]
    return None
