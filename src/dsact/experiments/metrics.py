"""The paper's metrics (spec section 8), computed from run directories.

* Average final return: per run, the highest evaluation return within the final 10% of the
  run's iterations; mean +- std over runs.
* Value-estimation bias: the ``value_bias`` column the trainer logs (``--bias-every``; the
  estimator is :class:`dsact.evaluate.BiasEstimator`); per run, the mean over the evaluations
  in the final 10% of iterations; mean +- std over runs.
* Seconds per 1000 iterations: training wall time (evaluation excluded) per 1000 iterations,
  between the first and the last logged evaluation of a run.
* Learning curves: mean over runs with a 95% confidence band (Student t over seeds).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..runs.logger import read_progress


@dataclass
class RunRecord:
    """One finished (or partial) run directory, as the reports see it."""
    path: Path
    env_id: str
    algo: str
    seed: int
    reward_scale: float
    iterations: int          # the run's target
    progress: dict[str, list[float]]

    @property
    def done(self) -> bool:
        it = self.progress.get("iteration", [])
        return bool(it) and int(it[-1]) >= self.iterations


def load_run(run_dir: Path) -> RunRecord | None:
    """The run in ``run_dir``, or None if it has no config.json / progress rows."""
    run_dir = Path(run_dir)
    try:
        cfg = json.loads((run_dir / "config.json").read_text())
        progress = read_progress(run_dir / "progress.csv")
    except (OSError, ValueError):
        return None
    if not progress:
        return None
    rc = cfg["run"]
    return RunRecord(run_dir, rc["env_id"], rc["algo"], int(rc["seed"]),
                     float(rc["reward_scale"]), int(rc["iterations"]), progress)


def final_window(progress: dict[str, list[float]], iterations: int, frac: float = 0.1):
    """Indices of the rows within the final ``frac`` of ``iterations``."""
    it = np.asarray(progress["iteration"])
    return np.flatnonzero(it > (1.0 - frac) * iterations)


def average_final_return(progress: dict[str, list[float]], iterations: int) -> float:
    """The highest evaluation return within the final 10% of iterations (the paper's benchmark table)."""
    idx = final_window(progress, iterations)
    if idx.size == 0:
        return math.nan
    return float(np.max(np.asarray(progress["eval_return_mean"])[idx]))


def final_bias(progress: dict[str, list[float]], iterations: int,
               estimator: str = "truncated") -> float:
    """Mean of the logged value bias over the final 10% of iterations (NaN if not logged).

    ``estimator``: ``"truncated"``, the authors' (the return cut at the time limit, as the
    paper's table): a run with ``bias_tail rollout`` logged it as ``value_bias_truncated``, one
    with ``truncated`` as ``value_bias``; ``"rollout"``, the return completed past the limit
    (``value_bias`` of the runs that logged both)."""
    rollout_run = "value_bias_truncated" in progress
    if estimator == "truncated":
        column = "value_bias_truncated" if rollout_run else "value_bias"
    elif estimator == "rollout":
        column = "value_bias" if rollout_run else None
    else:
        raise ValueError(f"estimator must be 'truncated' or 'rollout'; got {estimator!r}")
    if column not in progress:
        return math.nan
    idx = final_window(progress, iterations)
    vals = np.asarray(progress[column])[idx]
    vals = vals[np.isfinite(vals)]
    return float(np.mean(vals)) if vals.size else math.nan


def seconds_per_1000_iterations(progress: dict[str, list[float]]) -> float:
    """Training seconds (wall minus evaluation) per 1000 iterations, first to last row."""
    it = np.asarray(progress["iteration"])
    if it.size < 2:
        return math.nan
    train = np.asarray(progress["wall_s"]) - np.asarray(progress.get("eval_s", np.zeros(it.size)))
    return float((train[-1] - train[0]) / (it[-1] - it[0]) * 1000.0)


def return_at_env_steps(progress: dict[str, list[float]], env_steps: float) -> float:
    """The evaluation return at ``env_steps``, linearly interpolated between the evaluations
    around it (NaN past the run's last evaluation or before its first): the published curves
    are read the same way (benchmarks/published.py), so both sides of a table sample alike."""
    steps = np.asarray(progress.get("env_steps", []), np.float64)
    ret = np.asarray(progress.get("eval_return_mean", []), np.float64)
    keep = np.isfinite(steps) & np.isfinite(ret)
    steps, ret = steps[keep], ret[keep]
    if steps.size == 0 or not steps[0] <= env_steps <= steps[-1]:
        return math.nan
    return float(np.interp(env_steps, steps, ret))


def mean_std(values) -> tuple[float, float, int]:
    v = np.asarray([x for x in values if np.isfinite(x)], np.float64)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std()), int(v.size)


def mean_range(values, fmt: str = "{:.1f}") -> str:
    """"mean [min, max]" of the finite ``values`` (over seeds, in the benchmarks' tables);
    one value: itself; none: "--"."""
    v = [float(x) for x in values if np.isfinite(x)]
    if not v:
        return "--"
    if len(v) == 1:
        return fmt.format(v[0])
    return f"{fmt.format(np.mean(v))} [{fmt.format(min(v))}, {fmt.format(max(v))}]"


_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
         9: 2.262, 10: 2.228}


def confidence_band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and 95% half-width over runs (rows) of aligned curves: Student t with n-1
    degrees of freedom (1.96 beyond 10); zero width for one run."""
    curves = np.asarray(curves, np.float64)
    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, np.zeros_like(mean)
    t = _T975.get(n - 1, 1.96)
    return mean, t * curves.std(axis=0, ddof=1) / math.sqrt(n)


def aligned_curves(records: list[RunRecord], key: str = "eval_return_mean"):
    """(iterations, curves) on the iterations every run logged (runs share eval_every)."""
    if not records:
        return np.array([]), np.zeros((0, 0))
    common = set(records[0].progress["iteration"])
    for r in records[1:]:
        common &= set(r.progress["iteration"])
    its = np.array(sorted(common))
    curves = []
    for r in records:
        lookup = dict(zip(r.progress["iteration"], r.progress[key]))
        curves.append([lookup[i] for i in its])
    return its, np.array(curves, np.float64)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% (rliable's aggregate)."""
    v = np.sort(np.asarray(values, np.float64))
    n = v.size
    lo, hi = int(math.floor(0.25 * n)), int(math.ceil(0.75 * n))
    return float(v[lo:hi].mean()) if hi > lo else float(v.mean())


def bootstrap_ci(values, stat=iqm, reps: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap 95% interval of ``stat`` over ``values``."""
    v = np.asarray(values, np.float64)
    rng = np.random.default_rng(seed)
    boots = [stat(rng.choice(v, v.size, replace=True)) for _ in range(reps)]
    return float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))


def merge_earlier_rows(path: Path, rows: list[dict], key: tuple[str, ...],
                       numeric: tuple[str, ...]) -> list[dict]:
    """A study's per-run rows joined with those of an earlier report's CSV (``path``), whose
    run directories are gone (they stay on the machine that ran them; the CSV is what the
    docs keep): a row of ``rows`` replaces the earlier one with the same ``key`` fields.
    ``numeric`` names the columns read back as numbers (``seed`` as int). The earlier runs
    must have had the same budget and protocol; nothing in the CSV can check that."""
    import csv

    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"--merge: no such file {path}; give the CSV an earlier report wrote")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [k for k in (*key, *numeric) if k not in (reader.fieldnames or [])]
        if missing:
            raise SystemExit(f"--merge: {path} has no column(s) {', '.join(missing)}; is it"
                             " this study's CSV?")
        earlier = [{k: (int(v) if k == "seed" else float(v)) if k in numeric else v
                    for k, v in r.items()} for r in reader]
    have = {tuple(r[k] for k in key) for r in rows}
    kept = [r for r in earlier if tuple(r[k] for k in key) not in have]
    return kept + rows
