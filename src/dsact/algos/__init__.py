"""Algorithms. Each exposes ``init(key) -> TrainState``, a jitted ``step(state, batch)`` and
``make_act_fn(deterministic)``; the trainer needs nothing else."""

from .dsac import DSAC, Batch, TrainState

__all__ = ["DSAC", "Batch", "TrainState"]
