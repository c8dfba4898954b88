"""Exactly what the trainers call on an algorithm (tests/test_registry.py runs each trainer on
an algorithm wrapped so that nothing else is reachable).

The state an algorithm returns from ``init`` is a pytree with the policy's parameters under
``.actor`` and the number of updates done under ``.step``; the trainers look at nothing else
in it (they checkpoint and check it as a whole).
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class OffPolicyLearner(Protocol):
    """Called by :class:`dsact.training.Trainer`."""

    #: metrics that describe the update but are not used by it (the divergence guard skips them)
    diagnostic_metrics: tuple[str, ...]

    def init(self, key) -> Any:
        """The initial state pytree."""

    def step(self, state, batch, donate: bool = False, phase: int | None = None) -> tuple[Any, dict]:
        """One jitted update ``(state, batch) -> (state, metrics)``."""

    def multi_step(self, state, batches, donate: bool = False) -> tuple[Any, dict]:
        """k updates in one call, ``batches`` stacked on a leading axis."""

    def make_act_fn(self, deterministic: bool) -> Callable:
        """Jitted ``(actor_params, obs, key, counter) -> actions``."""

    def host_act(self, actor_params, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exploration actions by a numpy forward pass (host acting)."""

    def make_bias_probe(self) -> Callable:
        """Jitted ``(state, obs, key, counter) -> (action, log_prob, q, alpha)`` (value bias)."""

    def policy_actor(self, state) -> Any:
        """The actor's parameters as a policy on raw observations (obs_norm folded in)."""


@runtime_checkable
class OnPolicyLearner(Protocol):
    """Called by :class:`dsact.training.OnPolicyTrainer`."""

    #: metrics that describe the update but are not used by it (the divergence guard skips them)
    diagnostic_metrics: tuple[str, ...]

    def init(self, key) -> Any:
        """The initial state pytree."""

    def step(self, state, samples) -> tuple[Any, dict]:
        """One jitted update on a minibatch of prepared samples."""

    def prepare(self, state, rollout) -> Any:
        """Advantages and returns of a time-major rollout, flattened to samples."""

    def make_sample_fn(self) -> Callable:
        """Jitted ``(actor_params, obs, key, counter) -> (action, u, log_prob)`` for rollouts."""

    def make_act_fn(self, deterministic: bool) -> Callable:
        """Jitted ``(actor_params, obs, key, counter) -> actions``."""

    def policy_actor(self, state) -> Any:
        """The actor's parameters as a policy (``state.actor``)."""

    def updates_per_batch(self, batch_samples: int, minibatch: int) -> int:
        """Iterations (updates) one batch of ``batch_samples`` feeds."""


def members(protocol) -> tuple[str, ...]:
    """The names a protocol declares (methods and attributes)."""
    names = set(getattr(protocol, "__annotations__", {}))
    names |= {k for k, v in vars(protocol).items() if callable(v) and not k.startswith("_")}
    return tuple(sorted(names))
