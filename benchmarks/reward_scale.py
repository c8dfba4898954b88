"""Reward-scale sensitivity and the initial temperature: DSAC-T (and any other algorithm)
at several reward scales, with alpha starting at 1 whatever the scale (variant alpha-fixed:
``--init-alpha-scaling fixed``, the authors' code) and with alpha starting at the reward scale
(alpha-follows: ``--init-alpha-scaling follow``). dsact's default, ``down``, is alpha-follows
below scale 1 and alpha-fixed above it, so its runs are these ones.

    python benchmarks/reward_scale.py --env Pendulum-v1 --scales 0.01 1 10 --seeds 1 2 3 \
        --iterations 8000 --jobs 2 --out runs/reward-scale

At scale 1 the two variants are the same run, so it is trained once. Runs go through the
suite's runner (restartable: rerunning the command finishes what an interrupted one left)
into ``OUT/runs``; the report (``OUT/reward_scale.csv``, ``.md`` and ``.png``) gives per
algorithm, variant and scale the mean of the last 5 evaluations, the paper's average final
return (best evaluation in the final 10% of iterations) and the last logged alpha, each as
mean [min, max] over seeds, and the figure the last-5 mean against the scale.
"""

from __future__ import annotations

import argparse
import csv
import itertools
from pathlib import Path

import numpy as np

from dsact.envs.tasks import TASKS
from dsact.experiments.metrics import (average_final_return, load_run, mean_range,
                                       merge_earlier_rows)
from dsact.experiments.suite import RunSpec, checkpoint_every, default_eval_every, run_sweep

VARIANTS = {"alpha-fixed": ["--init-alpha-scaling", "fixed"],
            "alpha-follows": ["--init-alpha-scaling", "follow"]}


def plan(args) -> list[RunSpec]:
    env_id = TASKS[args.env].env_id if args.env in TASKS else args.env
    every = args.eval_every or default_eval_every(args.iterations)
    base = ["--eval-every", str(every), "--protocol", args.protocol,
            "--checkpoint-every", str(checkpoint_every(args.iterations, every)),
            *args.train_args.split()]
    runs = []
    for algo in args.algos:
        for scale in args.scales:
            # at scale 1 the variants are the same run: trained once, as alpha-follows
            variants = ["alpha-follows"] if scale == 1.0 else args.variants
            for variant in variants:
                flags = VARIANTS[variant]
                for seed in args.seeds:
                    runs.append(RunSpec(args.env, env_id, algo, seed, float(scale), args.iterations,
                                        f"{algo}__{variant}__rs{scale:g}__s{seed}", base + flags))
    return runs


def collect(out: Path) -> list[dict]:
    rows = []
    for run_dir in sorted((out / "runs").glob("*__rs*__s*")):
        rec = load_run(run_dir)
        if rec is None or not rec.done:
            continue
        algo, variant, _, _ = run_dir.name.split("__")
        returns = np.asarray(rec.progress["eval_return_mean"], float)
        alpha = np.asarray(rec.progress.get("alpha", [np.nan]), float)
        rows.append({"algo": algo, "variant": variant, "reward_scale": rec.reward_scale,
                     "seed": rec.seed, "last5_return": float(returns[-5:].mean()),
                     "final_return": average_final_return(rec.progress, rec.iterations),
                     "final_alpha": float(alpha[-1])})
    return rows


def _groups(rows):
    """(algo, variant, scale) -> rows; scale 1 belongs to both variants."""
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        variants = list(VARIANTS) if r["reward_scale"] == 1.0 else [r["variant"]]
        for v in variants:
            out.setdefault((r["algo"], v, r["reward_scale"]), []).append(r)
    return dict(sorted(out.items()))


def report(rows: list[dict], out: Path, random_return: float | None = None, what: str = "") -> str:
    with open(out / "reward_scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["algo", "variant", "reward_scale", "seed", "last5_return",
                               "final_return", "final_alpha"])
        w.writeheader()
        w.writerows(rows)
    lines = ["| algo | initial alpha | reward scale | seeds | mean of last 5 evaluations |"
             " average final return | last alpha |", "|---|---|---|---|---|---|---|"]
    groups = _groups(rows)
    for (algo, variant, scale), rs in groups.items():
        start = "1" if variant == "alpha-fixed" else "reward scale"
        lines.append(f"| {algo} | {start} | {scale:g} | {len(rs)} | "
                     f"{mean_range(r['last5_return'] for r in rs)} | "
                     f"{mean_range(r['final_return'] for r in rs)} | "
                     f"{mean_range((r['final_alpha'] for r in rs), '{:.3g}')} |")
    text = "\n".join(lines) + "\n"
    (out / "reward_scale.md").write_text(text)
    _plot(groups, out / "reward_scale.png", random_return, what)
    return text


def _plot(groups, path: Path, random_return, what: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for algo, variant in sorted({(a, v) for a, v, _ in groups}):
        keys = sorted(k for k in groups if k[:2] == (algo, variant))
        scales = [k[2] for k in keys]
        if scales == [1.0]:
            continue  # only the scale-1 run, which the other variant's line already shows
        vals = [[r["last5_return"] for r in groups[k]] for k in keys]
        mean = [np.mean(v) for v in vals]
        label = f"{algo}, alpha starts at " + ("1" if variant == "alpha-fixed" else "the reward scale")
        line, = ax.plot(scales, mean, marker="o", label=label)
        ax.fill_between(scales, [min(v) for v in vals], [max(v) for v in vals],
                        color=line.get_color(), alpha=0.2)
    # dsact's default (init_alpha_scaling down) is alpha-follows below scale 1 and
    # alpha-fixed above it: its curve, wherever both variants ran
    styles = itertools.cycle([":", "--", "-."])
    for algo in sorted({a for a, _, _ in groups}):
        keys = [(algo, "alpha-follows" if c < 1.0 else "alpha-fixed", c)
                for c in sorted({k[2] for k in groups if k[0] == algo})]
        if len(keys) > 1 and all(k in groups for k in keys):
            ax.plot([k[2] for k in keys], [np.mean([r["last5_return"] for r in groups[k]])
                                           for k in keys],
                    color="black", ls=next(styles), lw=1.5, marker="x",
                    label=f"{algo}, dsact's default: alpha starts at min(1, scale)")
    if random_return is not None:
        ax.axhline(random_return, color="gray", ls="--", lw=1, label="random policy")
    ax.set_xscale("log")
    ax.set_xlabel("reward scale")
    ax.set_ylabel("mean of the last 5 evaluations (unscaled return)")
    ax.set_title(f"reward-scale sensitivity{': ' + what if what else ''}\n(mean over seeds,"
                 " band: min to max)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Pendulum-v1", help="a suite task name or a gymnasium env id")
    p.add_argument("--algos", nargs="+", default=["dsac-t"])
    p.add_argument("--scales", type=float, nargs="+", default=[0.01, 1.0, 10.0])
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS),
                   help="where alpha starts (default: both); a second command with other"
                        " --algos/--variants and the same --out adds to the same report")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--iterations", type=int, default=8000)
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--protocol", default="paper")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--train-args", default="", help="more `dsact train` flags for every run")
    p.add_argument("--random-return", type=float, default=None,
                   help="the random policy's return, drawn as a line")
    p.add_argument("--out", default="runs/reward-scale")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--merge", type=Path, default=None, metavar="CSV",
                   help="an earlier report's reward_scale.csv (e.g. the one in docs/benchmarks)"
                        " whose runs are not in OUT: its rows join the report, and a run in OUT"
                        " replaces the row of the same algo, variant, scale and seed")
    args = p.parse_args()
    out = Path(args.out)
    if not args.report_only:
        counts = run_sweep(plan(args), out, jobs=args.jobs, experiment="reward-scale")
        if counts["stopped"]:
            raise SystemExit(130)  # stopped by a signal: rerun to continue
    what = f"{args.env}, {args.iterations} iterations, {args.protocol} protocol"
    out.mkdir(parents=True, exist_ok=True)  # --report-only may name a new folder
    rows = collect(out)
    if args.merge is not None:
        rows = merge_earlier_rows(args.merge, rows, ("algo", "variant", "reward_scale", "seed"),
                                  ("reward_scale", "seed", "last5_return", "final_return",
                                   "final_alpha"))
    print(report(rows, out, args.random_return, what), end="")
    print(f"wrote {out / 'reward_scale.csv'}, {out / 'reward_scale.md'}, {out / 'reward_scale.png'}")


if __name__ == "__main__":
    main()
