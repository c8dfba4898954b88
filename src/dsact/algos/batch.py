"""A minibatch of transitions, as the off-policy updates read it."""

from __future__ import annotations

from typing import NamedTuple

import jax


class Batch(NamedTuple):
    """A minibatch of transitions; ``terminated`` is 1.0 only for true terminal states."""
    obs: jax.Array          # (B, obs_dim)
    action: jax.Array       # (B, act_dim), in the env's action units
    reward: jax.Array       # (B,), already multiplied by the reward scale
    next_obs: jax.Array     # (B, obs_dim)
    terminated: jax.Array   # (B,)
