"""Full-state checkpoints of a training run, safe and atomic.

This module only does files: what a checkpoint holds is the trainer's
:meth:`~dsact.training.TrainerBase.state_dict`. A checkpoint
``<run_dir>/checkpoints/ckpt_<iteration>.msgpack`` holds the whole TrainState
(networks, targets, optimiser states, log_alpha, b/omega averages, RNG key, counters), the
replay buffer (optional, on by default), the metrics not yet logged, and in its metadata the
host-side counters, the numpy RNG state and the evaluation history. It is written with
:func:`dsact.runs.serialization.save_arrays` (temp file + fsync + rename), so a crash mid-write
leaves the previous checkpoint intact; the newest ``keep`` are kept.

Exactness: a checkpoint ends the current training episodes (the envs are reset from a seed
derived from the iteration), in a straight-through run as in a resumed one. With the buffer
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


def save_checkpoint(trainer, keep: int, include_buffer: bool | None = None) -> tuple[Path, int]:
    """Write ``trainer.state_dict(include_buffer)`` to the run's next checkpoint file and keep
    the newest ``keep``; returns ``(path, bytes)``."""
    d = checkpoint_dir(trainer.run_dir)
    d.mkdir(parents=True, exist_ok=True)
    arrays, meta = trainer.state_dict(include_buffer)
    meta = {"kind": "checkpoint", **meta}
    path = d / f"ckpt_{trainer.iteration:09d}.msgpack"
    if os.environ.get("DSACT_TEST_KILL_IN_CHECKPOINT") == str(trainer.iteration):
        _die_mid_write(path, arrays, meta)  # test hook: a crash half-way through the write
    size = serialization.save_arrays(path, arrays, meta)
    for old in list_checkpoints(trainer.run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path, size


def load_checkpoint(trainer, path: Path) -> None:
    """Restore ``trainer`` (built from the same config) from the checkpoint at ``path``."""
    arrays, meta = serialization.load_arrays(path)
    if meta.get("kind") != "checkpoint":
        raise FileFormatError(f"{path}: not a dsact checkpoint (kind={meta.get('kind')!r})")
    trainer.load_state_dict(arrays, meta, where=str(path))


def _die_mid_write(path: Path, arrays, meta) -> None:
    """The real streamed writer, killed (as by kill -9) half-way through the temp file
    (used by the tests only)."""
    total = sum(np.asarray(v).nbytes for v in arrays.values())
    serialization.save_arrays(path, arrays, meta, _die_after_bytes=total // 2)
