"""Run-directory output: progress.csv, TensorBoard events, the learning-curve PNG."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Mapping

from .outputs import save_figure

#: progress.csv always starts with these; training metrics follow in sorted order. ``wall_s``
#: is the run's wall-clock time when this evaluation started, ``eval_s`` the part of it spent
#: in earlier evaluations (so ``wall_s - eval_s`` is the training time).
BASE_COLUMNS = ["iteration", "env_steps", "wall_s", "eval_s", "eval_return_mean", "eval_return_std",
                "eval_return_min", "eval_return_max", "train_return_mean"]


class RunLogger:
    """Appends one row per evaluation to ``progress.csv`` and the same scalars to TensorBoard."""

    def __init__(self, run_dir: Path, metric_names: list[str], tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self.columns = BASE_COLUMNS + sorted(metric_names)
        self.path = self.run_dir / "progress.csv"
        self._file = open(self.path, "w", newline="")
        # "\n", not the csv module's default "\r\n": a run's files are read by Unix tools.
        self._csv = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction="ignore",
                                   lineterminator="\n")
        self._csv.writeheader()
        self._file.flush()
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter  # imported lazily: slow import
            self._tb = SummaryWriter(str(self.run_dir / "tb"))

    def write_csv(self, row: Mapping[str, float]) -> None:
        self._csv.writerow({k: _fmt(row.get(k)) for k in self.columns})
        self._file.flush()
        os.fsync(self._file.fileno())

    def log(self, row: Mapping[str, float]) -> None:
        self.write_csv(row)
        if self._tb is not None:
            step = int(row["env_steps"])
            for k in self.columns[3:]:
                v = row.get(k)
                if v is not None and math.isfinite(v):
                    self._tb.add_scalar(k, v, step)
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v


def read_progress(path: Path) -> dict[str, list[float]]:
    """progress.csv as columns of floats (empty cells -> nan)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows] for k in rows[0]}


def plot_learning_curve(run_dir: Path, title: str | None = None) -> Path:
    """Evaluation return (mean +- std over episodes) against env steps and wall time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    run_dir = Path(run_dir)
    p = read_progress(run_dir / "progress.csv")
    out = run_dir / "learning_curve.png"
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    if p:
        mean, std = np.array(p["eval_return_mean"]), np.array(p["eval_return_std"])
        for ax, xk, xl in ((axes[0], "env_steps", "environment steps"),
                           (axes[1], "wall_s", "wall-clock seconds")):
            x = np.array(p[xk])
            ax.plot(x, mean, color="C0", lw=2, label="eval return (mean)")
            ax.fill_between(x, mean - std, mean + std, color="C0", alpha=0.25, label="+- std")
            ax.set_xlabel(xl)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("evaluation return")
        axes[0].legend(loc="lower right")
    fig.suptitle(title or run_dir.name)
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out
