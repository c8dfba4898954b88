"""A run's state, what a trainer owns to continue a run exactly: :meth:`RunState.state_dict`
(the algorithm's state, the replay buffer, the metrics not yet logged, counters, random
streams, the evaluation history), loading it back, and writing it as a checkpoint. A
checkpoint file is exactly ``state_dict``'s output (:mod:`dsact.runs.checkpoint`); resuming reads
the newest one (:func:`dsact.training.lifecycle.resume_run`).

A scheduled checkpoint restarts the training episodes (from a seed derived from the
iteration), in a run that goes straight through as in a resumed one, so both see the same
envs. A checkpoint taken because the run was stopped (Ctrl-C, SIGTERM) is not one the
straight run takes: it keeps the episodes under way instead (how each began, the actions
since, the return counters: :meth:`~dsact.sampling.vector.VectorSampler.episode_state`), and
resuming replays them, so the resumed run is the one that never stopped. A sampler that
cannot (Ray's) restarts them, and the resumed run says it is not exact."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ..runs import serialization
from ..errors import CheckpointWriteError


class RunState:
    """The state and checkpoint part of :class:`~dsact.training.base.TrainerBase`: it reads
    the trainer's ``state``, ``sampler``, ``log``, ``rng``, counters and (off-policy)
    ``buffer``; a loop adds its own random streams and buffer through the ``_rng_state`` /
    ``_load_rng_state`` / ``_load_buffer`` / ``buffered_in_checkpoint`` calls."""

    holds_buffer = False  # whether checkpoints can hold a replay buffer (the off-policy loop's)

    def state_dict(self, include_buffer: bool | None = None,
                   episodes: bool = False) -> tuple[dict[str, np.ndarray], dict]:
        """Everything needed to continue this run exactly, as ``(arrays, meta)``: named numpy
        arrays (the algorithm's state, the replay buffer unless ``include_buffer`` is False --
        default: the run's ``checkpoint_buffer`` -- and the metrics not yet logged) and
        JSON-able metadata (counters, RNG states, the evaluation history). ``episodes``: also
        the training episodes under way, to be continued rather than restarted (``meta
        ["episodes"]``: "kept", or "restarted" where the sampler cannot keep them). A
        checkpoint file is exactly this (:mod:`dsact.runs.checkpoint`)."""
        self.log.finished(self, wait=True)  # the history is complete in a checkpoint
        if include_buffer is None:
            include_buffer = self.config.run.checkpoint_buffer
        include_buffer = bool(include_buffer and self.holds_buffer)
        arrays = serialization.flatten_pytree(jax.device_get(self.state), "state/")
        if include_buffer:
            for k, v in self.buffer.state_dict().items():
                arrays[f"buffer/{k}"] = v
        pending = jax.device_get(self.pending_metrics)
        for k in (pending[0] if pending else {}):
            arrays[f"pending/{k}"] = np.array([np.asarray(p[k]) for p in pending])
        meta = {
            "config": self.config.to_dict(), "env": self.spec.to_dict(),
            "iteration": self.iteration, "act_calls": self.act_calls, "wall_s": self.wall_s,
            **self.log.state_dict(), "n_pending": len(pending),
            "buffer_included": include_buffer,
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            **self._rng_state(), **self.sampler.state_dict(),
        }
        if episodes:
            kept = self.sampler.episode_state()
            meta["episodes"] = "restarted" if kept is None else "kept"
            if kept is not None:
                arrays.update(kept[0])
                meta["episode_state"] = json.dumps(kept[1])  # 128-bit RNG states: not msgpack
        return arrays, meta

    def _rng_state(self) -> dict:
        return {}

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict, where: str = "state",
                        fork: bool = False) -> None:
        """Continue from :meth:`state_dict`'s output (this trainer built from the same
        config); the training episodes restart as after a scheduled checkpoint, or continue
        where the checkpoint kept them (a stopped run's). ``where`` names the
        source in error messages. ``fork``: this is a new run starting from another run's
        checkpoint (``DSACT.load`` of a checkpoint): everything carries on but the evaluation
        log and the wall clock, which are this run's own."""
        self.state = jax.device_put(
            serialization.unflatten_like(self.state, arrays, "state/", where))
        self._load_buffer(arrays, meta, where)
        n = int(meta["n_pending"])
        names = [k[len("pending/"):] for k in arrays if k.startswith("pending/")]
        self.pending_metrics = [{k: arrays[f"pending/{k}"][i] for k in names} for i in range(n)]
        self.iteration = int(meta["iteration"])
        self.sampler.load_state_dict(meta)
        self.act_calls = int(meta["act_calls"])
        if not fork:
            self.wall_s = float(meta["wall_s"])
            self.log.load_state_dict(meta)
        self.rng.bit_generator.state = json.loads(meta["numpy_rng"])
        self._load_rng_state(meta)
        self._continue_episodes(arrays, meta, where)

    def _continue_episodes(self, arrays, meta, where: str) -> None:
        """The episodes under way at a stopped run's checkpoint, replayed (in a resumed run
        and in a fork alike); anything else (a scheduled checkpoint, a replay that fails)
        restarts them, and a stopped run that cannot continue exactly says so."""
        why = None
        if meta.get("episodes") == "kept":  # a fork too: it trains as the resumed run would
            why = self.sampler.load_episode_state(arrays, json.loads(meta["episode_state"]))
            if why is None:
                return
        elif meta.get("episodes") == "restarted":
            why = "its sampler could not keep them"
        self.restart_episodes()
        if why is not None:
            print(f"dsact: {where} was written when the run was stopped, with training episodes"
                  f" under way; they restart instead ({why}), so the run continues from"
                  f" iteration {self.iteration} but not bit-identically to one that never"
                  " stopped", file=sys.stderr, flush=True)

    def _load_buffer(self, arrays, meta, where: str = "state") -> None:
        pass

    def _load_rng_state(self, meta) -> None:
        pass

    def restart_episodes(self) -> None:
        self.sampler.restart(self.config.run.seed + 7919 * (self.iteration + 1))

    def checkpoint(self, keep_episodes: bool = False) -> tuple[Path, int, float]:
        """Write a full-state checkpoint, then restart the episodes (a scheduled checkpoint,
        which a run that goes straight through takes too) or, with ``keep_episodes`` (a
        stopped run's), keep them in the checkpoint and go on; returns (path, bytes, s)."""
        from ..runs.checkpoint import save_checkpoint

        rc = self.config.run
        self.guard.require_finite(self.state, self.iteration)  # always a state worth resuming
        t = time.perf_counter()
        try:
            path, size = save_checkpoint(self, rc.keep_checkpoints, episodes=keep_episodes)
        except OSError as exc:
            newest = self._newest_checkpoint()
            then = (f"the previous checkpoint {newest} is intact: free disk space (or use"
                    f" --no-checkpoint-buffer) and continue with `dsact train --resume"
                    f" {self.run_dir}`" if newest else
                    "the run has no earlier checkpoint to continue from: free disk space and"
                    " start it again with the same command and --overwrite")
            raise CheckpointWriteError(
                f"could not write the checkpoint at iteration {self.iteration} in {self.run_dir}"
                f" ({exc.strerror or exc}); {then}") from None
        if not keep_episodes:
            self.restart_episodes()
        return path, size, time.perf_counter() - t

    def _newest_checkpoint(self) -> Path | None:
        from ..runs.checkpoint import list_checkpoints
        kept = list_checkpoints(self.run_dir)
        return kept[-1] if kept else None

    def buffered_in_checkpoint(self) -> int:
        """Replay transitions a checkpoint of this run holds."""
        return 0
