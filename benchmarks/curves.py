"""Run directories side by side: evaluation return and the learning diagnostics against env steps.

    python benchmarks/curves.py RUN_DIR [RUN_DIR ...] --out FIGURE.png [--title TEXT]
        [--label RUN_DIR=NAME ...] [--keys eval_return_mean alpha entropy q_mean_1 sigma_mean_1]

One panel per progress.csv column (``--keys``), one line per run; runs that share a label
(``--label`` maps a run directory to a variant's name, several seeds to one name) are drawn
in one colour. What a study of one setting looks like on the curve: the temperature, the
policy's entropy, the critic's mean and spread beside the return.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dsact.runs.logger import read_progress

KEYS = ("eval_return_mean", "train_return_mean", "alpha", "entropy", "q_mean_1", "sigma_mean_1")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (each with progress.csv)")
    ap.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    ap.add_argument("--title", default="", help="the figure's title")
    ap.add_argument("--label", nargs="*", default=[], metavar="RUN_DIR=NAME",
                    help="a variant's name for a run directory (default: its folder name)")
    ap.add_argument("--keys", nargs="+", default=list(KEYS), help="progress.csv columns to draw")
    args = ap.parse_args()
    labels = {}
    for pair in args.label:
        run, sep, name = pair.partition("=")
        if not sep:
            ap.error(f"--label {pair!r}: write RUN_DIR=NAME")
        labels[Path(run).resolve()] = name
    for run in args.runs:
        if not (run / "progress.csv").is_file():
            ap.error(f"{run} has no progress.csv")
    if args.out.exists() or not args.out.parent.is_dir():
        ap.error(f"--out {args.out}: name a new file in an existing folder")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [labels.get(run.resolve(), run.name) for run in args.runs]
    colours = {name: f"C{k}" for k, name in enumerate(dict.fromkeys(names))}
    cols = min(3, len(args.keys))
    rows = -(-len(args.keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    drawn = set()
    for run, name in zip(args.runs, names):
        progress = read_progress(run / "progress.csv")
        for ax, key in zip(axes.flat, args.keys):
            if key not in progress:
                continue
            ax.plot(progress["env_steps"], progress[key], color=colours[name], lw=1.2,
                    label=name if name not in drawn else None)
        drawn.add(name)
    for ax, key in zip(axes.flat, args.keys):
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("env steps", fontsize=8)
        ax.grid(alpha=0.3)
        if key == "alpha":
            ax.set_yscale("log")
    for ax in list(axes.flat)[len(args.keys):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    if args.title:
        fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
