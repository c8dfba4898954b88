"""Reports of a sweep directory in the paper's layout: tables (Markdown + LaTeX) and figures.

``write_report(DIR)`` reads every run under ``DIR/runs`` (or DIR itself) and writes to
``DIR/report/``:

* ``table_return.md/.tex`` -- Table 2: tasks x algorithms, average final return mean +- std
  over seeds, the best mean per task in bold, and the paper's DSAC-T and SAC numbers in
  adjacent columns;
* ``table_bias.md/.tex`` -- Table 3: the value-estimation bias by the authors' estimator (the
  return cut at the time limit), with the paper's DSAC-T column (only when runs logged a value
  bias); ``table_bias_rollout.md/.tex`` the same with the return completed past the limit
  (runs with ``bias_tail rollout``, the default);
* ``table_cost.md`` -- seconds per 1000 iterations per algorithm and task, next to the paper's
  Humanoid figures;
* ``curves_<task>.png`` (one per task) and ``curves_grid.png`` -- mean evaluation return with a
  95% confidence band over seeds, against iterations;
* ``reward_scale.png`` -- when runs at several reward scales exist: curves per scale and the
  final return against the scale, per algorithm (Fig. 5);
* ``table_env_steps.md`` -- per task and algorithm, the evaluation return at 25k, 50k and
  100k env steps (the marks the runs reach), mean [min, max] over seeds, and the wall time
  per run, as the sample-efficiency literature reports it (``mujoco-100k``);
* ``aggregate.md`` -- IQM of normalised scores (return / |paper DSAC-T return|) across
  tasks, with a bootstrap 95% interval, per algorithm (rliable style), when >= 2 tasks.

Every table's header says how many seeds and iterations the numbers come from.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections import defaultdict
from pathlib import Path

from .. import registry
from ..envs.tasks import TASKS, task_for_env
from .metrics import (RunRecord, aligned_curves, average_final_return, bootstrap_ci,
                      confidence_band, final_bias, iqm, load_run, mean_range, mean_std,
                      return_at_env_steps, seconds_per_1000_iterations)
from .suite import recorded_machines
from ..runs.outputs import save_figure, write_output

ENV_STEP_MARKS = (25_000, 50_000, 100_000)
PAPER_COST = {"dsac-t": 35.51, "dsacv1": 29.00, "sac": 35.02, "td3": 31.41, "ddpg": 25.20}
ALGO_ORDER = tuple(registry.ALGORITHMS)  # tables list algorithms in the registry's order


def collect(directory: Path) -> list[RunRecord]:
    directory = Path(directory)
    root = directory / "runs" if (directory / "runs").is_dir() else directory
    recs = [load_run(p) for p in sorted(root.iterdir()) if p.is_dir()]
    return [r for r in recs if r is not None]


def _task_name(env_id: str) -> str:
    t = task_for_env(env_id)
    return t.name if t is not None else env_id


def _order(algos) -> list[str]:
    known = [a for a in ALGO_ORDER if a in algos]
    return known + sorted(a for a in algos if a not in ALGO_ORDER)


def _fmt(mean: float, std: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "--"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def incomplete_cells(directory: Path, records: list[RunRecord]) -> dict[tuple[str, str], str]:
    """Per (task, algo) cell of the sweep in ``directory`` whose planned runs (sweep.json)
    are not all complete, which are not: ``"1 of 3 seeds: s2 at 200 of 300 iterations, s3
    missing"``. A report of a sweep under way says so in each cell it shows."""
    import json

    try:
        planned = json.loads((Path(directory) / "sweep.json").read_text()).get("runs", [])
    except (OSError, ValueError):
        return {}
    reached = {r.path.name: (int(r.progress["iteration"][-1]), r.iterations) for r in records}
    cells: dict[tuple[str, str], list] = defaultdict(list)
    for run in planned:
        if float(run.get("reward_scale", 1.0)) != 1.0:
            continue
        at = reached.get(run["name"])
        why = ("missing" if at is None else
               f"at {at[0]:,} of {int(run['iterations']):,} iterations"
               if at[0] < int(run["iterations"]) else None)
        cells[(_task_name(run["env_id"]), run["algo"])].append((run["seed"], why))
    notes = {}
    for cell, seeds in cells.items():
        short = [f"s{seed} {why}" for seed, why in seeds if why is not None]
        if short:
            notes[cell] = (f"{len(seeds) - len(short)} of {len(seeds)} seeds:"
                           f" {', '.join(short)}")
    return notes


def _table(cells: dict, tasks: list[str], algos: list[str], paper_cols: dict[str, dict],
           higher_is_better: bool | None, digits: int, caption: str,
           notes: dict | None = None):
    """(markdown, latex) of a tasks x algos table of (mean, std, n) cells; ``notes``: a cell's
    remark after its value (:func:`incomplete_cells`)."""
    head = ["Task", *algos, *paper_cols]
    md = [f"*{caption}*", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    tex = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}",
           r"\begin{tabular}{l" + "c" * (len(head) - 1) + "}", r"\toprule",
           " & ".join(head).replace("_", r"\_") + r" \\", r"\midrule"]
    for task in tasks:
        means = {a: cells.get((task, a), (math.nan,))[0] for a in algos}
        finite = {a: m for a, m in means.items() if math.isfinite(m)}
        best = None
        if finite and higher_is_better is not None:
            best = (max if higher_is_better else min)(finite, key=finite.get)
        elif finite:  # bias: closest to zero
            best = min(finite, key=lambda a: abs(finite[a]))
        row_md, row_tex = [task], [task]
        for a in algos:
            m, s, _ = cells.get((task, a), (math.nan, math.nan, 0))
            text = _fmt(m, s, digits)
            if notes and (task, a) in notes:
                text += f" ({notes[(task, a)]})"
            row_md.append(f"**{text}**" if a == best else text)
            t = text.replace("±", r"$\pm$")
            row_tex.append(rf"\textbf{{{t}}}" if a == best else t)
        for col in paper_cols.values():
            v = col.get(task)
            row_md.append("--" if v is None else f"{v:g}")
            row_tex.append("--" if v is None else f"{v:g}")
        md.append("| " + " | ".join(row_md) + " |")
        tex.append(" & ".join(row_tex) + r" \\")
    tex += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(md) + "\n", "\n".join(tex) + "\n"


def _groups(records: list[RunRecord]):
    by = defaultdict(list)
    for r in records:
        by[(_task_name(r.env_id), r.algo, r.reward_scale)].append(r)
    return by


def _budget(records) -> str:
    its = sorted({r.iterations for r in records})
    seeds = sorted({r.seed for r in records})
    return (f"{len(seeds)} seed(s) {', '.join(map(str, seeds))}; "
            f"{' / '.join(f'{i:,}' for i in its)} iterations per run")


def write_report(directory: Path) -> list[Path]:
    """Tables and figures of the sweep in ``directory`` (written by ``dsact suite run``,
    which leaves its sweep.json there) into ``directory/report``; returns the paths. Any
    other folder is refused before anything is written: its runs would be pooled as seeds of
    one setting whatever their budgets."""
    from ..errors import ConfigError

    directory = Path(directory)
    if not (directory / "sweep.json").is_file():
        raise ConfigError(f"{directory} is not a sweep directory (no sweep.json): `dsact suite"
                          " report` reads what `dsact suite run` writes")
    records = collect(directory)
    if not records:
        raise ConfigError(f"{directory} holds no run directories with progress.csv")
    final = directory / "report"
    final.mkdir(exist_ok=True)
    # Written into a folder beside it and moved in once complete: a report that fails half-way
    # (a full disk) leaves the previous one as it was, not a mix of the two.
    out = Path(tempfile.mkdtemp(prefix=".report-", dir=directory))
    try:
        written = _write_all(directory, records, out)
        for path in written:
            os.replace(path, final / path.name)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return [final / path.name for path in written]


def _write_all(directory: Path, records: list[RunRecord], out: Path) -> list[Path]:
    """Every table and figure of :func:`write_report` into ``out``; returns their paths."""
    written: list[Path] = []
    groups = _groups(records)
    unit = [r for r in records if r.reward_scale == 1.0] or records
    tasks = [t for t in TASKS if any(_task_name(r.env_id) == t for r in unit)]
    tasks += sorted({_task_name(r.env_id) for r in unit} - set(tasks))
    algos = _order({r.algo for r in unit})
    budget = _budget(records)

    ret_cells, bias_cells, rollout_cells, cost_cells = {}, {}, {}, {}
    for (task, algo, scale), recs in groups.items():
        if scale != 1.0 and any(r.reward_scale == 1.0 for r in unit):
            continue
        ret_cells[(task, algo)] = mean_std(average_final_return(r.progress, r.iterations) for r in recs)
        bias_cells[(task, algo)] = mean_std(final_bias(r.progress, r.iterations) for r in recs)
        rollout_cells[(task, algo)] = mean_std(final_bias(r.progress, r.iterations, "rollout")
                                               for r in recs)
        cost_cells[(task, algo)] = mean_std(seconds_per_1000_iterations(r.progress) for r in recs)

    paper_ret = {"paper DSAC-T": {t: TASKS[t].paper_dsac_t for t in tasks if t in TASKS},
                 "paper SAC": {t: TASKS[t].paper_sac for t in tasks if t in TASKS}}
    notes = incomplete_cells(directory, records)
    if notes:
        budget += "; a cell whose runs are not all complete says which are missing or short"
    md, tex = _table(ret_cells, tasks, algos, paper_ret, True, 1,
                     f"Average final return (max evaluation in the final 10% of iterations),"
                     f" mean ± std over seeds; {budget}", notes)
    written += _write(out, "table_return", md, tex)
    paper_bias = {"paper DSAC-T": {t: TASKS[t].paper_bias for t in tasks if t in TASKS}}
    for name, cells, paper, what in (
            ("table_bias", bias_cells, paper_bias,
             "the true soft return cut at the env's time limit, the authors' estimator"),
            ("table_bias_rollout", rollout_cells, {},
             "the true soft return completed past the time limit (bias_tail rollout)")):
        if not any(math.isfinite(c[0]) for c in cells.values()):
            continue
        bias_algos = [a for a in algos if any(math.isfinite(cells.get((t, a), (math.nan,))[0])
                                              for t in tasks)]
        md, tex = _table(cells, tasks, bias_algos, paper, None, 2,
                         f"Value-estimation bias (twin-minimum Q minus {what}), mean over the"
                         f" final 10% of iterations, ± std over seeds; {budget}", notes)
        written += _write(out, name, md, tex)
    md, _ = _table(cost_cells, tasks, algos, {}, False, 2,
                   f"Seconds per 1000 iterations (training only), mean ± std over runs; {budget}",
                   notes)
    md += "\nPaper (Humanoid, their hardware): " + ", ".join(
        f"{a} {v} s" for a, v in PAPER_COST.items()) + "\n"
    write_output(out / "table_cost.md", md)
    written.append(out / "table_cost.md")

    table = _env_steps_table(groups, tasks, algos, recorded_machines(directory))
    if table:
        write_output(out / "table_env_steps.md", table)
        written.append(out / "table_env_steps.md")
    written += _curves(out, groups, tasks, algos, budget)
    written += _reward_scale(out, groups, budget)
    agg = _aggregate(ret_cells, tasks, algos)
    if agg:
        write_output(out / "aggregate.md", agg)
        written.append(out / "aggregate.md")
    return written


def _env_steps_table(groups, tasks, algos, machines: list[str]) -> str | None:
    """Returns at fixed env steps (the marks some run reaches) and wall time per run."""
    recs = [r for (_, _, scale), rs in groups.items() if scale == 1.0 for r in rs]
    reach = max((max(r.progress.get("env_steps", [0])) for r in recs), default=0)
    marks = [m for m in ENV_STEP_MARKS if m <= reach]
    if not marks:
        return None
    head = ["Task", "algo", "seeds", *(f"return at {m // 1000}k env steps" for m in marks),
            "wall time per run (min)"]
    lines = [f"*Evaluation return at fixed env steps (interpolated between evaluations), mean"
             f" [min, max] over seeds; machine: {'; '.join(machines) or 'not recorded'}*", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task in tasks:
        for algo in algos:
            rs = groups.get((task, algo, 1.0), [])
            if not rs:
                continue
            cells = [mean_range([return_at_env_steps(r.progress, m) for r in rs], "{:,.0f}")
                     for m in marks]
            wall = mean_range([r.progress["wall_s"][-1] / 60 for r in rs], "{:.0f}")
            lines.append(f"| {task} | {algo} | {len(rs)} | " + " | ".join(cells) + f" | {wall} |")
    return "\n".join(lines) + "\n"


def _write(out: Path, stem: str, md: str, tex: str) -> list[Path]:
    write_output(out / f"{stem}.md", md)
    write_output(out / f"{stem}.tex", tex)
    return [out / f"{stem}.md", out / f"{stem}.tex"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _plot_task(ax, groups, task, algos, scale=1.0):
    for k, algo in enumerate(algos):
        recs = groups.get((task, algo, scale), [])
        if not recs:
            continue
        its, curves = aligned_curves(recs)
        if its.size == 0:
            continue
        mean, half = confidence_band(curves)
        ax.plot(its, mean, color=f"C{k}", lw=1.8, label=f"{algo} (n={len(recs)})")
        ax.fill_between(its, mean - half, mean + half, color=f"C{k}", alpha=0.2)
    ax.set_title(task)
    ax.set_xlabel("iterations")
    ax.grid(alpha=0.3)


def _curves(out: Path, groups, tasks, algos, budget) -> list[Path]:
    plt = _plt()
    written = []
    for task in tasks:
        fig, ax = plt.subplots(figsize=(6, 4))
        _plot_task(ax, groups, task, algos)
        ax.set_ylabel("average return (95% CI over seeds)")
        ax.legend(fontsize=8)
        fig.suptitle(budget, fontsize=8)
        fig.tight_layout()
        path = out / f"curves_{task}.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        written.append(path)
    cols = min(4, len(tasks))
    rows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        _plot_task(ax, groups, task, algos)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, [lab.split(" (")[0] for lab in labels], loc="lower center",
               ncol=len(labels), fontsize=9)
    fig.suptitle(f"Learning curves, mean and 95% CI; {budget}", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    path = out / "curves_grid.png"
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return written + [path]


def _reward_scale(out: Path, groups, budget) -> list[Path]:
    by_task = defaultdict(set)
    for (task, algo, scale) in groups:
        by_task[task].add(scale)
    tasks = [t for t, scales in by_task.items() if len(scales) > 1]
    if not tasks:
        return []
    plt = _plt()
    task = tasks[0]
    scales = sorted(by_task[task])
    algos = _order({a for (t, a, s) in groups if t == task})
    fig, axes = plt.subplots(1, len(scales) + 1, figsize=(4 * (len(scales) + 1), 3.5))
    for ax, scale in zip(axes, scales):
        _plot_task(ax, groups, task, algos, scale)
        ax.set_title(f"{task}, reward scale {scale:g}")
    ax = axes[-1]
    for k, algo in enumerate(algos):
        pts = [(s, *mean_std(average_final_return(r.progress, r.iterations)
                             for r in groups.get((task, algo, s), []))) for s in scales]
        pts = [p for p in pts if p[3] > 0]
        if pts:
            ax.errorbar([p[0] for p in pts], [p[1] for p in pts], [p[2] for p in pts],
                        color=f"C{k}", marker="o", capsize=3, label=algo)
    ax.set_xscale("log")
    ax.set_xlabel("reward scale")
    ax.set_ylabel("average final return (unscaled)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(budget, fontsize=9)
    fig.tight_layout()
    path = out / "reward_scale.png"
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return [path]


def _aggregate(cells, tasks, algos) -> str:
    tasks = [t for t in tasks if t in TASKS and TASKS[t].paper_dsac_t]
    if len(tasks) < 2:
        return ""
    lines = ["| algo | IQM of return / paper DSAC-T return | 95% bootstrap CI | tasks |",
             "|---|---|---|---|"]
    for a in algos:
        vals = [cells[(t, a)][0] / abs(TASKS[t].paper_dsac_t) for t in tasks
                if (t, a) in cells and math.isfinite(cells[(t, a)][0])]
        if len(vals) < 2:
            continue
        lo, hi = bootstrap_ci(vals)
        lines.append(f"| {a} | {iqm(vals):.3f} | [{lo:.3f}, {hi:.3f}] | {len(vals)} |")
    return "\n".join(lines) + "\n"
