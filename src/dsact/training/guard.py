"""The divergence guard: a run stops, naming the iteration and its last good checkpoint, when
the state or a metric its update uses is no longer finite."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, NoReturn

import jax
import numpy as np

from ..errors import TrainingDivergedError

ADVICE = "Try a smaller learning rate or reward scale."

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
    """Whether every floating leaf of ``tree`` is finite: one transfer, checked on the host (a
    jitted check compiled a program per state layout, ~1 CPU-s each, for a check made once per
    log row and checkpoint)."""
    leaves = jax.device_get(jax.tree_util.tree_leaves(tree))
    return all(np.isfinite(x).all() for x in map(np.asarray, leaves)
               if np.issubdtype(x.dtype, np.floating))


class DivergenceGuard:
    """Stops a run whose state, or a metric its update uses, is no longer finite, with a
    :class:`TrainingDivergedError` that names the iteration, the cause and the last good
    checkpoint (every checkpoint is written from a finite state). Diagnostics the update
    does not use (``diagnostic_metrics``, e.g. DSAC's NLL) are logged but never stop a run.
    ``newest_checkpoint()``: the run's newest checkpoint file, or None."""

    def __init__(self, run_dir: Path, diagnostic_metrics, newest_checkpoint: Callable[[], Path | None]):
        self.run_dir, self.diagnostic = Path(run_dir), tuple(diagnostic_metrics)
        self.newest_checkpoint = newest_checkpoint

    def check(self, state, pending: list[dict], iteration: int) -> dict[str, float]:
        """The means of the ``pending`` update metrics (a row's training columns), after
        checking them and ``state`` (networks, targets, optimisers, alpha, b, omega)."""
        metrics, bad = mean_metrics(jax.device_get(pending))
        bad = [k for k in bad if k not in self.diagnostic]
        if bad or not all_finite(state):
            self.stop(f"non-finite {', '.join(bad) or 'parameters'}", iteration)
        return metrics

    def require_finite(self, state, iteration: int) -> None:
        """Stop unless every floating leaf of ``state`` is finite (before a checkpoint)."""
        if not all_finite(state):
            self.stop("non-finite parameters", iteration)

    def stop(self, what: str, iteration: int) -> NoReturn:
        newest = self.newest_checkpoint()
        last = (f"the last good checkpoint is {newest}" if newest else
                "no checkpoint had been written yet")
        raise TrainingDivergedError(
            f"training diverged at iteration {iteration}: {what}; {last}, and the other"
            f" files written so far in {self.run_dir} are kept. {ADVICE}",
            cause=f"training diverged at iteration {iteration}: {what}")
