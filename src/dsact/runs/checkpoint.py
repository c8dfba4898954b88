"""Full-state checkpoints of a training run, safe and atomic.

This module only does files: what a checkpoint holds is the trainer's
:meth:`~dsact.training.TrainerBase.state_dict`. A checkpoint
``<run_dir>/checkpoints/ckpt_<iteration>.msgpack`` holds the whole TrainState
(networks, targets, optimiser states, log_alpha, b/omega averages, RNG key, counters), the
replay buffer (optional, on by default), the metrics not yet logged, and in its metadata the
host-side counters, the numpy RNG state and the evaluation history. It is written with
:func:`dsact.runs.serialization.save_arrays` (temp file + fsync + rename), so a crash mid-write
leaves the previous checkpoint intact; the newest ``keep`` are kept.

Exactness: a scheduled checkpoint ends the current training episodes (the envs are reset from
a seed derived from the iteration), in a straight-through run as in a resumed one; the
checkpoint of a stopped run keeps them instead, and resuming replays them
(:mod:`dsact.training.state`). With the buffer
included, a stopped-and-resumed run then produces the same progress.csv rows as one that ran
straight through (apart from wall_s and eval_s). Without the buffer, learning continues from the saved
networks but the minibatches differ.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from . import serialization
from .serialization import FileFormatError

_NAME = re.compile(r"^ckpt_(\d{9})\.msgpack$")


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Complete checkpoint files, oldest first (temp files of interrupted writes are ignored)."""
    d = checkpoint_dir(run_dir)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if _NAME.match(p.name))


def save_checkpoint(trainer, keep: int, include_buffer: bool | None = None,
                    episodes: bool = False) -> tuple[Path, int]:
    """Write ``trainer.state_dict(include_buffer, episodes)`` to the run's next checkpoint
    file and keep the newest ``keep``; returns ``(path, bytes)``."""
    d = checkpoint_dir(trainer.run_dir)
    d.mkdir(parents=True, exist_ok=True)
    arrays, meta = trainer.state_dict(include_buffer, episodes=episodes)
    meta = {"kind": "checkpoint", **meta}
    path = d / f"ckpt_{trainer.iteration:09d}.msgpack"
    if os.environ.get("DSACT_TEST_KILL_IN_CHECKPOINT") == str(trainer.iteration):
        _die_mid_write(path, arrays, meta)  # test hook: a crash half-way through the write
    size = serialization.save_arrays(path, arrays, meta)
    for old in list_checkpoints(trainer.run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path, size


def read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """A checkpoint's ``(arrays, meta)``, sizes and checksums checked; a file that is not a
    complete dsact checkpoint raises :class:`FileFormatError`."""
    arrays, meta = serialization.load_arrays(path)
    if meta.get("kind") != "checkpoint":
        raise FileFormatError(f"{path}: not a dsact checkpoint (kind={meta.get('kind')!r})")
    return arrays, meta


def newest_intact_checkpoint(run_dir: Path) -> tuple[Path, dict, dict, list[tuple[Path, str]]]:
    """The newest checkpoint of ``run_dir`` that reads back whole, as ``(path, arrays, meta,
    damaged)``; ``damaged``: the newer ones that do not, with why (a truncated write, a disk
    error). Raises :class:`FileFormatError` naming each file when none is intact."""
    damaged = []
    for path in reversed(list_checkpoints(run_dir)):
        try:
            arrays, meta = read_checkpoint(path)
        except (FileFormatError, OSError) as exc:
            damaged.append((path, str(exc)))
            continue
        return path, arrays, meta, damaged
    raise FileFormatError(f"{run_dir}: no checkpoint reads back whole ("
                          + "; ".join(why for _, why in damaged) + ")")


def set_damaged_aside(damaged: list[tuple[Path, str]], used: Path) -> list[Path]:
    """Rename each damaged checkpoint ``ckpt_N.msgpack`` to ``ckpt_N.msgpack.damaged`` (kept
    to look at, no longer the newest) and say so on stderr; returns the new paths."""
    import sys

    moved = []
    for path, why in damaged:
        aside = path.with_name(path.name + ".damaged")
        os.replace(path, aside)
        moved.append(aside)
        print(f"dsact: {why}; resuming from {used.name} instead (the damaged file is kept as"
              f" {aside.name})", file=sys.stderr, flush=True)
    return moved


def load_checkpoint(trainer, path: Path) -> None:
    """Restore ``trainer`` (built from the same config) from the checkpoint at ``path``."""
    arrays, meta = read_checkpoint(path)
    trainer.load_state_dict(arrays, meta, where=str(path))


def _die_mid_write(path: Path, arrays, meta) -> None:
    """The real streamed writer, killed (as by kill -9) half-way through the temp file
    (used by the tests only)."""
    total = sum(np.asarray(v).nbytes for v in arrays.values())
    serialization.save_arrays(path, arrays, meta, _die_after_bytes=total // 2)
