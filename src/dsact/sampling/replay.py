"""A numpy ring buffer of transitions.

Storage grows by doubling up to ``capacity``, so a 1e6-slot buffer of Humanoid observations
costs memory in proportion to what has been stored, not 3 GB at start-up. Floating-point
fields are stored as float32; integer fields (uint8 images) keep their dtype, and the jitted
update casts them to float32 on the device.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np


class ReplayBuffer:
    """Fixed-capacity FIFO of transitions with uniform sampling over the filled slots.

    ``spec`` maps each field name to ``(shape, dtype)`` of ONE transition, e.g.
    ``{"obs": ((17,), np.float32), "reward": ((), np.float32)}``.
    """

    def __init__(self, capacity: int, spec: Mapping[str, tuple[tuple[int, ...], np.dtype]],
                 initial_capacity: int = 4096):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.spec = {k: (tuple(shape), _storage_dtype(dtype)) for k, (shape, dtype) in spec.items()}
        self._allocated = min(self.capacity, int(initial_capacity))
        self._data = {k: np.zeros((self._allocated, *shape), dtype)
                      for k, (shape, dtype) in self.spec.items()}
        self.pos = 0  # next slot to write
        self.size = 0  # filled slots
        self.total_added = 0

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes held by the filled part of the storage."""
        return sum(a[: self.size].nbytes for a in self._data.values())

    def _grow(self, needed: int) -> None:
        new = self._allocated
        while new < needed:
            new = min(self.capacity, new * 2)
        for k, arr in self._data.items():
            bigger = np.zeros((new, *arr.shape[1:]), arr.dtype)
            bigger[: self._allocated] = arr
            self._data[k] = bigger
        self._allocated = new

    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        """Append ``n`` transitions (each field has a leading axis of size n), oldest overwritten."""
        n = len(next(iter(batch.values())))
        if set(batch) != set(self.spec):
            raise KeyError(f"expected fields {sorted(self.spec)}, got {sorted(batch)}")
        if n > self.capacity:  # only the newest `capacity` survive anyway
            batch = {k: v[-self.capacity:] for k, v in batch.items()}
            n = self.capacity
        if self.size + n > self._allocated and self._allocated < self.capacity:
            self._grow(min(self.capacity, self.size + n))
        idx = (self.pos + np.arange(n)) % self.capacity
        for k, v in batch.items():
            self._data[k][idx] = v
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.capacity, self.size + n))
        self.total_added += n

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        """``batch_size`` transitions drawn uniformly (with replacement) from the filled slots."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return {k: v[idx] for k, v in self._data.items()}

    # --- checkpointing ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        """Filled contents in insertion-independent slot order, plus the ring counters."""
        out = {f"data/{k}": v[: self.size] for k, v in self._data.items()}
        out["pos"] = np.asarray(self.pos, np.int64)
        out["total_added"] = np.asarray(self.total_added, np.int64)
        return out

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        size = len(state[f"data/{next(iter(self.spec))}"])
        if size > self.capacity:
            raise ValueError(f"buffer holds {size} transitions but capacity is {self.capacity}")
        self._allocated = max(min(self.capacity, 4096), size)
        self._data = {}
        for k, (shape, dtype) in self.spec.items():
            src = np.asarray(state[f"data/{k}"])
            if src.shape != (size, *shape):
                raise ValueError(f"buffer field {k!r} has shape {src.shape}, expected"
                                 f" {(size, *shape)}")
            if size == self._allocated and src.dtype == dtype and src.flags.writeable \
                    and src.flags.c_contiguous and src.flags.owndata:
                self._data[k] = src  # adopt the loaded array: no second copy of a big buffer
            else:
                self._data[k] = np.zeros((self._allocated, *shape), dtype)
                self._data[k][:size] = src
        self.size = size
        self.pos = int(state["pos"])
        self.total_added = int(state["total_added"])


def _storage_dtype(dtype) -> np.dtype:
    dtype = np.dtype(dtype)
    return np.dtype(np.float32) if np.issubdtype(dtype, np.floating) else dtype


class FrameReplayBuffer:
    """A replay buffer for image observations that stores each frame once.

    Transitions arrive step-major from ``stride`` envs (row t * stride + i is env i's step t,
    as the samplers produce them), so the next observation of the transition in slot j is
    the observation stored in slot j + stride, the same env's next step. Where that does not
    hold -- the episode ended (the next frame is the final one, not the reset that follows),
    the episodes were restarted (checkpoints), or slot j + stride is not written yet (the
    newest step) -- the next frame goes to a small side pool, one frame per such transition;
    it is checked frame by frame, not assumed. A 200k-slot buffer of 96x96x3 frames is then
    about 5.5 GB instead of 11. Same interface as :class:`ReplayBuffer`.
    """

    def __init__(self, capacity: int, spec: Mapping[str, tuple[tuple[int, ...], np.dtype]],
                 stride: int = 1, initial_capacity: int = 4096):
        if set(spec) != {"obs", "action", "reward", "next_obs", "terminated"}:
            raise KeyError(f"expected the transition fields, got {sorted(spec)}")
        if spec["obs"] != spec["next_obs"]:
            raise ValueError("obs and next_obs must have the same shape and dtype")
        if capacity < 1 or stride < 1:
            raise ValueError(f"capacity and stride must be >= 1, got {capacity}, {stride}")
        self.spec = {k: (tuple(shape), _storage_dtype(dtype)) for k, (shape, dtype) in spec.items()}
        self.stride = int(stride)
        rest = {k: v for k, v in self.spec.items() if k != "next_obs"}
        self._ring = ReplayBuffer(capacity, rest, initial_capacity)
        self.capacity = self._ring.capacity
        frame_shape, frame_dtype = self.spec["obs"]
        # next_ref[j] >= 0: index into the pool; -1: the next frame is in slot j + stride
        self._next_ref = np.full(self.capacity, -1, np.int64)
        self._pool = np.zeros((0, *frame_shape), frame_dtype)
        self._free: list[int] = []
        self._tail: np.ndarray = np.zeros(0, np.int64)  # slots of the newest step

    # the counters of the ring
    pos = property(lambda self: self._ring.pos)
    size = property(lambda self: self._ring.size)
    total_added = property(lambda self: self._ring.total_added)

    def __len__(self) -> int:
        return self._ring.size

    @property
    def frame_bytes(self) -> int:
        shape, dtype = self.spec["obs"]
        return int(np.prod(shape)) * np.dtype(dtype).itemsize

    @property
    def pool_frames(self) -> int:
        """Next frames kept apart (episode ends, restarts, the newest step)."""
        return len(self._pool) - len(self._free)

    @property
    def nbytes(self) -> int:
        return self._ring.nbytes + self.pool_frames * self.frame_bytes + self.size * 8

    def _pool_put(self, frames: np.ndarray) -> np.ndarray:
        n = len(frames)
        while len(self._free) < n:  # grow by doubling
            old = len(self._pool)
            new = max(64, 2 * old)
            bigger = np.zeros((new, *self._pool.shape[1:]), self._pool.dtype)
            bigger[:old] = self._pool
            self._pool = bigger
            self._free.extend(range(new - 1, old - 1, -1))
        refs = np.array([self._free.pop() for _ in range(n)], np.int64)
        if n:
            self._pool[refs] = frames
        return refs

    def _release(self, slots: np.ndarray) -> None:
        refs = self._next_ref[slots]
        held = refs[refs >= 0]
        self._free.extend(int(r) for r in held)
        self._next_ref[slots] = -1

    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        if set(batch) != set(self.spec):
            raise KeyError(f"expected fields {sorted(self.spec)}, got {sorted(batch)}")
        n, s = len(batch["obs"]), self.stride
        if n % s:
            raise ValueError(f"add {n} transitions: not whole steps of {s} envs")
        obs, next_obs = batch["obs"], batch["next_obs"]
        if n > self.capacity:
            keep = (self.capacity // s) * s
            batch = {k: v[-keep:] for k, v in batch.items()}
            obs, next_obs, n = batch["obs"], batch["next_obs"], keep
        # The previous newest step: its next frames are this batch's first observations?
        if len(self._tail):
            linked = np.all((self._pool[self._next_ref[self._tail]] == obs[:s]).reshape(s, -1), axis=1)
            self._release(self._tail[linked])
        slots = (self.pos + np.arange(n)) % self.capacity
        self._release(slots)  # overwritten slots give their pool frames back
        self._ring.add({k: v for k, v in batch.items() if k != "next_obs"})
        apart = np.ones(n, bool)  # next frame kept in the pool
        if n > s:
            apart[:-s] = ~np.all((next_obs[:-s] == obs[s:]).reshape(n - s, -1), axis=1)
        self._next_ref[slots[apart]] = self._pool_put(next_obs[apart])
        self._tail = slots[-s:]

    def _next_frames(self, idx: np.ndarray) -> np.ndarray:
        refs = self._next_ref[idx]
        apart = refs >= 0
        # (the successor of a pooled slot may not be allocated yet: read slot 0 instead)
        succ = np.where(apart, 0, (idx + self.stride) % self.capacity)
        out = self._ring._data["obs"][succ]
        if apart.any():
            out[apart] = self._pool[refs[apart]]
        return out

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, np.ndarray]:
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        out = {k: v[idx] for k, v in self._ring._data.items()}
        out["next_obs"] = self._next_frames(idx)
        return out

    # --- checkpointing ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        out = self._ring.state_dict()
        refs = self._next_ref[: self.size]
        apart = np.flatnonzero(refs >= 0)
        out["frames/apart_slots"] = apart.astype(np.int64)
        out["frames/apart_next"] = self._pool[refs[apart]]
        out["frames/tail"] = self._tail.astype(np.int64)
        out["frames/stride"] = np.asarray(self.stride, np.int64)
        return out

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        if int(state["frames/stride"]) != self.stride:
            raise ValueError(f"the buffer was written with {int(state['frames/stride'])} envs;"
                             f" this run has {self.stride}")
        self._ring.load_state_dict({k: v for k, v in state.items() if not k.startswith("frames/")})
        self._next_ref[:] = -1
        self._pool = np.zeros((0, *self._pool.shape[1:]), self._pool.dtype)
        self._free = []
        apart = np.asarray(state["frames/apart_slots"], np.int64)
        self._next_ref[apart] = self._pool_put(np.asarray(state["frames/apart_next"]))
        self._tail = np.asarray(state["frames/tail"], np.int64)


def replay_memory_bytes(capacity: int, obs_shape, obs_dtype, act_dim: int,
                        frame_once: bool) -> int:
    """Bytes a full buffer of ``capacity`` transitions holds (the pool of episode-end frames,
    about one frame per episode, not counted)."""
    obs = int(np.prod(obs_shape)) * _storage_dtype(obs_dtype).itemsize
    per = obs * (1 if frame_once else 2) + 4 * act_dim + 4 + 4 + (8 if frame_once else 0)
    return int(capacity) * per
