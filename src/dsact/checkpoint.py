"""Full-state checkpoints of a training run, safe and atomic.

A checkpoint ``<run_dir>/checkpoints/ckpt_<iteration>.msgpack`` holds the whole TrainState
(networks, targets, optimiser states, log_alpha, b/omega averages, RNG key, counters), the
replay buffer (optional, on by default), the metrics not yet logged, and in its metadata the
host-side counters, the numpy RNG state and the evaluation history. It is written with
:func:`dsact.serialization.save_arrays` (temp file + fsync + rename), so a crash mid-write
leaves the previous checkpoint intact; the newest ``keep`` are kept.

Exactness: a checkpoint ends the current training episodes (the envs are reset from a seed
derived from the iteration), in a straight-through run as in a resumed one. With the buffer
included, a stopped-and-resumed run then produces the same progress.csv rows as one that ran
straight through (apart from wall_s and eval_s). Without the buffer, learning continues from the saved
networks but the minibatches differ.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import jax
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


def save_checkpoint(trainer, keep: int, include_buffer: bool) -> tuple[Path, int]:
    """Write the trainer's full state; returns ``(path, bytes)``."""
    d = checkpoint_dir(trainer.run_dir)
    d.mkdir(parents=True, exist_ok=True)
    arrays = serialization.flatten_pytree(jax.device_get(trainer.state), "state/")
    if include_buffer:
        for k, v in trainer.buffer.state_dict().items():
            arrays[f"buffer/{k}"] = v
    pending = jax.device_get(trainer._pending)
    for k in (pending[0] if pending else {}):
        arrays[f"pending/{k}"] = np.array([np.asarray(p[k]) for p in pending])
    meta = {
        "kind": "checkpoint", "config": trainer.config.to_dict(), "env": trainer.spec.to_dict(),
        "iteration": trainer.iteration, "env_steps": trainer.sampler.env_steps,
        "act_calls": trainer.act_calls, "wall_s": trainer.wall_s, "eval_s": trainer.eval_s,
        "best_return": trainer.best_return if np.isfinite(trainer.best_return) else None,
        "history": trainer.history, "n_pending": len(pending),
        "finished_returns": list(trainer.sampler._finished),
        "buffer_included": include_buffer,
        "numpy_rng": json.dumps(trainer.rng.bit_generator.state),
        "act_rng": json.dumps(trainer.act_rng.bit_generator.state),
    }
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
    trainer.state = jax.device_put(
        serialization.unflatten_like(trainer.state, arrays, "state/", str(path)))
    if meta["buffer_included"]:
        trainer.buffer.load_state_dict(
            {k[len("buffer/"):]: v for k, v in arrays.items() if k.startswith("buffer/")})
    elif int(meta["iteration"]) > 0:
        trainer.random_warmup = False  # no buffer: the trained policy refills a minibatch
    n = int(meta["n_pending"])
    names = [k[len("pending/"):] for k in arrays if k.startswith("pending/")]
    trainer._pending = [{k: arrays[f"pending/{k}"][i] for k in names} for i in range(n)]
    trainer.iteration = int(meta["iteration"])
    trainer.sampler.env_steps = int(meta["env_steps"])
    trainer.sampler._finished = [float(x) for x in meta["finished_returns"]]
    trainer.act_calls = int(meta["act_calls"])
    trainer.wall_s = float(meta["wall_s"])
    trainer.eval_s = float(meta.get("eval_s", 0.0))
    trainer.best_return = -np.inf if meta["best_return"] is None else float(meta["best_return"])
    trainer.history = list(meta["history"])
    trainer.rng.bit_generator.state = json.loads(meta["numpy_rng"])
    if "act_rng" in meta:
        trainer.act_rng.bit_generator.state = json.loads(meta["act_rng"])
    trainer.restart_episodes()


def _die_mid_write(path: Path, arrays, meta) -> None:
    """The real streamed writer, killed (as by kill -9) half-way through the temp file
    (used by the tests only)."""
    total = sum(np.asarray(v).nbytes for v in arrays.values())
    serialization.save_arrays(path, arrays, meta, _die_after_bytes=total // 2)
