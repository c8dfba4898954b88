"""The algorithm's defaults by a multi-seed study: critic_loss x init_log_alpha for DSAC-T.

    python benchmarks/defaults_grid.py --tasks Pendulum-v1 HalfCheetah-v5 BipedalWalker-v3 \
        --seeds 1 2 3 --iterations 20000 --iterations-for Pendulum-v1=8000 --jobs 2 \
        --out runs/defaults-grid

Every cell of {paper, official, official-2025} x {init_log_alpha 0, 1} (DSAC-T only, the
paper protocol unless ``--protocol``) has its runs in ``OUT/<critic_loss>__a<init_log_alpha>``;
all cells are one sweep of the suite's runner (so ``--jobs`` stays filled from cell to cell),
restartable: rerunning the command finishes what an interrupted one left. ``--critic-losses``
and ``--init-log-alphas`` run part of the grid; the report then scores the cells that were
run. The report (``OUT/defaults_grid.csv`` and ``.md``) gives per task and cell the paper's
average final return (per run the best evaluation in the final 10% of iterations) and the
mean evaluation return over the whole run (the area under the curve per iteration), each as
mean [min, max] over seeds, and per cell a score: on each task
the cell's mean final return placed between the worst (0) and the best (1) cell, averaged
over tasks. The best cell on average is the one the defaults should be.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from dsact.config import CRITIC_LOSSES
from dsact.envs.tasks import TASKS
from dsact.experiments.metrics import (average_final_return, load_run, mean_range,
                                       merge_earlier_rows)
from dsact.experiments.suite import RunSpec, checkpoint_every, default_eval_every, run_sweep

INIT_LOG_ALPHAS = (0.0, 1.0)


def cells() -> list[tuple[str, float]]:
    return [(loss, a) for loss in CRITIC_LOSSES for a in INIT_LOG_ALPHAS]


def cell_name(loss: str, init_log_alpha: float) -> str:
    return f"{loss}__a{init_log_alpha:g}"


def cell_runs(args, loss: str, init_log_alpha: float) -> list[RunSpec]:
    """The cell's runs, as the suite's runner takes them; a task is a suite task name
    (HalfCheetah: its env id from the task table) or any gymnasium env id (Pendulum-v1)."""
    runs = []
    for task in args.tasks:
        iterations = args.iterations_for.get(task, args.iterations)
        every = args.eval_every or default_eval_every(iterations)
        extra = ["--critic-loss", loss, "--init-log-alpha", repr(init_log_alpha),
                 "--protocol", args.protocol, "--eval-every", str(every),
                 "--checkpoint-every", str(checkpoint_every(iterations, every)),
                 *args.train_args.split()]
        env_id = TASKS[task].env_id if task in TASKS else task
        runs += [RunSpec(task, env_id, "dsac-t", seed, 1.0, iterations,
                         f"{task}__dsac-t__s{seed}", extra, group=cell_name(loss, init_log_alpha))
                 for seed in args.seeds]
    return runs


def collect(out: Path) -> list[dict]:
    """One row per finished run: task, cell, seed, final return, mean return."""
    rows = []
    for loss, a in cells():
        for run_dir in sorted((out / cell_name(loss, a) / "runs").glob("*__dsac-t__s*")):
            rec = load_run(run_dir)
            if rec is None or not rec.done:
                continue
            returns = np.asarray(rec.progress["eval_return_mean"], float)
            rows.append({"task": run_dir.name.split("__")[0], "critic_loss": loss,
                         "init_log_alpha": a, "seed": rec.seed,
                         "final_return": average_final_return(rec.progress, rec.iterations),
                         "mean_return": float(returns.mean())})
    return rows


def scores(rows: list[dict]) -> dict[tuple[str, float], float]:
    """Per cell: on each task, (cell mean - worst cell mean) / (best - worst) of the final
    return, averaged over the tasks every cell has runs of."""
    tasks = sorted({r["task"] for r in rows})
    grid = _present(rows)  # the cells that were run (all six unless narrowed)
    per: dict[tuple[str, float], list[float]] = {}
    for task in tasks:
        means = {c: np.mean([r["final_return"] for r in rows if r["task"] == task
                             and (r["critic_loss"], r["init_log_alpha"]) == c]) for c in grid
                 if any(r["task"] == task and (r["critic_loss"], r["init_log_alpha"]) == c
                        for r in rows)}
        if len(means) < len(grid):
            continue
        lo, hi = min(means.values()), max(means.values())
        for c, m in means.items():
            per.setdefault(c, []).append(1.0 if hi == lo else (m - lo) / (hi - lo))
    return {c: float(np.mean(v)) for c, v in per.items()}


def _present(rows: list[dict]) -> list[tuple[str, float]]:
    have = {(r["critic_loss"], float(r["init_log_alpha"])) for r in rows}
    return [c for c in cells() if c in have]


def report(rows: list[dict], out: Path) -> str:
    with open(out / "defaults_grid.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["task", "critic_loss", "init_log_alpha", "seed", "final_return",
                               "mean_return"])
        w.writeheader()
        w.writerows(rows)
    tasks = sorted({r["task"] for r in rows})
    score = scores(rows)
    lines = ["| critic_loss | init_log_alpha | " + " | ".join(
        f"{t} final | {t} mean over run" for t in tasks) + " | score (0 worst .. 1 best) |",
        "|---|---|" + "---|---|" * len(tasks) + "---|"]
    best = max(score, key=score.get) if score else None
    for c in _present(rows):
        cols = []
        for t in tasks:
            mine = [r for r in rows if r["task"] == t and (r["critic_loss"], r["init_log_alpha"]) == c]
            cols += [mean_range(r["final_return"] for r in mine), mean_range(r["mean_return"] for r in mine)]
        s = f"{score[c]:.2f}" if c in score else "--"
        if c == best:
            s = f"**{s}**"
        lines.append(f"| {c[0]} | {c[1]:g} | " + " | ".join(cols) + f" | {s} |")
    text = "\n".join(lines) + "\n"
    (out / "defaults_grid.md").write_text(text)
    return text


def _task_iterations(pairs: list[str]) -> dict[str, int]:
    out = {}
    for pair in pairs:
        task, _, n = pair.partition("=")
        if not n.isdigit():
            raise SystemExit(f"--iterations-for takes TASK=N pairs; got {pair!r}")
        out[task] = int(n)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["Pendulum-v1", "HalfCheetah-v5", "BipedalWalker-v3"],
                   help="suite task names or gymnasium env ids")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--iterations", type=int, default=20_000)
    p.add_argument("--iterations-for", nargs="*", default=[], metavar="TASK=N")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--protocol", default="paper")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--critic-losses", nargs="+", choices=CRITIC_LOSSES, default=list(CRITIC_LOSSES),
                   help="run only these rows of the grid (the report scores the cells run)")
    p.add_argument("--init-log-alphas", type=float, nargs="+", choices=INIT_LOG_ALPHAS,
                   default=list(INIT_LOG_ALPHAS), help="run only these columns of the grid")
    p.add_argument("--train-args", default="", help="more `dsact train` flags for every run")
    p.add_argument("--out", default="runs/defaults-grid")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--merge", type=Path, default=None, metavar="CSV",
                   help="an earlier report's defaults_grid.csv (e.g. the one in docs/benchmarks)"
                        " whose runs are not in OUT: its rows join the report, and a run in OUT"
                        " replaces the row of the same task, cell and seed")
    args = p.parse_args()
    args.iterations_for = _task_iterations(args.iterations_for)
    out = Path(args.out)
    if not args.report_only:
        # one sweep over every cell, so --jobs stays filled across cells
        chosen = [(loss, a) for loss, a in cells()
                  if loss in args.critic_losses and a in args.init_log_alphas]
        counts = run_sweep([r for loss, a in chosen for r in cell_runs(args, loss, a)], out,
                           jobs=args.jobs, experiment="defaults-grid")
        if counts["stopped"]:
            raise SystemExit(130)  # stopped by a signal: rerun to continue
    out.mkdir(parents=True, exist_ok=True)  # --report-only may name a new folder
    rows = collect(out)
    if args.merge is not None:
        rows = merge_earlier_rows(args.merge, rows, ("task", "critic_loss", "init_log_alpha", "seed"),
                                  ("init_log_alpha", "seed", "final_return", "mean_return"))
    print(report(rows, out), end="")
    print(f"wrote {out / 'defaults_grid.csv'}, {out / 'defaults_grid.md'}")


if __name__ == "__main__":
    main()
