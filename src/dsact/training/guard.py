"""The divergence guard: a run stops, naming the iteration and its last good checkpoint, when
the state or a metric its update uses is no longer finite."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

#: Metrics that are NaN on iterations without an actor update (policy delay): their means
#: count only the updated iterations.
ACTOR_METRICS = ("actor_loss", "entropy")


def mean_metrics(pending: list[dict]) -> tuple[dict[str, float], list[str]]:
    """Mean of each metric over the iterations since the last log, and the names of the
    metrics that were non-finite."""
    means, bad = {}, []
    for k in (pending[0] if pending else {}):
        vals = np.array([float(np.asarray(p[k])) for p in pending])
        if k in ACTOR_METRICS:
            vals = vals[~np.isnan(vals)]
        if vals.size and not np.all(np.isfinite(vals)):
            bad.append(k)
        means[k] = float(np.mean(vals)) if vals.size else math.nan
    return means, bad


def all_finite(tree) -> bool:
    """Whether every floating leaf of ``tree`` is finite (one device call)."""
    leaves = [x for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return bool(jax.device_get(_finite(leaves)))


@jax.jit
def _finite(leaves):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
