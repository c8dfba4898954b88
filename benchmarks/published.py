"""The published reference rows of the MuJoCo 100k table, recomputed from the released result files.

    git clone https://github.com/dojeon-ai/SimbaV2
    git clone https://github.com/Holiday-Robot/FlashSAC
    python benchmarks/published.py --simbav2 SimbaV2 --flashsac FlashSAC \
        [--out docs/benchmarks/mujoco-100k/published.csv]

Each repository publishes per-seed evaluation curves (columns exp_name, env_name, seed, metric,
env_step, value): SimbaV2's `results/baseline/` holds the authors' runs of SimbaV2 (UTD 2),
CrossQ and SAC; FlashSAC's `results/stateRL_cpusim/` holds FlashSAC and its XQC baseline. For
each method, task and target env step (25k, 50k, 100k) this takes every seed's `avg_return` at
the target: the logged value of a step within 0.5% of it (SAC's 49,998 and 99,996), else the
linear interpolation between the two logged steps around it if they lie at most 10% of the
target apart (CrossQ's 24k and 26k), else none (SAC logs every 16,666 steps, XQC and SimbaV2
every 50k, FlashSAC every 100k). It prints the mean and [min, max] over seeds. The table is data, not code: the files are read, never vendored, and the source
(repository, commit, file) is named in every row written.
"""

from __future__ import annotations

import argparse
import csv
import io
import statistics
import subprocess
import sys
from pathlib import Path

TASKS = ("HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "Humanoid-v4")
TARGETS = (25_000, 50_000, 100_000)
EXACT, BRACKET = 0.005, 0.10  # fractions of the target env step (see above)

#: (method, repository flag, file inside that repository)
SOURCES = (
    ("FlashSAC", "flashsac", "results/stateRL_cpusim/FlashSAC.csv"),
    ("XQC", "flashsac", "results/stateRL_cpusim/baseline/XQC.csv"),
    ("CrossQ", "simbav2", "results/baseline/crossq.csv"),
    ("SimbaV2 (UTD 2)", "simbav2", "results/baseline/simbaV2_utd2.csv"),
    ("SAC", "simbav2", "results/baseline/sac.csv"),
)
REPOSITORIES = {"simbav2": "dojeon-ai/SimbaV2", "flashsac": "Holiday-Robot/FlashSAC"}


def read_text(repo: Path, path: str) -> tuple[str, str]:
    """(the file's text, the commit it was read at) from a clone, or from a bare git directory
    (a mirror without a work tree) at its HEAD."""
    git = ["git", "-C", str(repo)]
    commit = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True)
    sha = commit.stdout.strip() if commit.returncode == 0 else "unknown"
    if (repo / path).is_file():
        return (repo / path).read_text(), sha
    shown = subprocess.run([*git, "show", f"HEAD:{path}"], capture_output=True, text=True)
    if shown.returncode != 0:
        sys.exit(f"published.py: error: {repo} has no {path} (is it a clone of the repository?)")
    return shown.stdout, sha


def curves(text: str) -> dict[tuple[str, str], dict[float, float]]:
    """(task, seed) -> {env_step: average return} for the MuJoCo tasks of the table."""
    out: dict[tuple[str, str], dict[float, float]] = {}
    for row in csv.DictReader(io.StringIO(text)):
        if row["env_name"] in TASKS and row["metric"] == "avg_return":
            out.setdefault((row["env_name"], row["seed"]), {})[float(row["env_step"])] = \
                float(row["value"])
    return out


def at(curve: dict[float, float], target: int) -> float | None:
    """A seed's return at ``target`` env steps, or None where its log is too coarse there."""
    nearest = min(curve, key=lambda s: abs(s - target))
    if abs(nearest - target) <= EXACT * target:
        return curve[nearest]
    below = [s for s in curve if s < target]
    above = [s for s in curve if s > target]
    if not below or not above:
        return None
    lo, hi = max(below), min(above)
    if hi - lo > BRACKET * target:
        return None
    return curve[lo] + (curve[hi] - curve[lo]) * (target - lo) / (hi - lo)


def rows(method: str, text: str, source: str) -> list[dict]:
    by_task = curves(text)
    out = []
    for task in TASKS:
        seeds = {seed: c for (t, seed), c in by_task.items() if t == task}
        for target in TARGETS:
            values = [v for v in (at(c, target) for c in seeds.values()) if v is not None]
            out.append({"method": method, "task": task, "env_steps": target,
                        "seeds": len(values),
                        "mean": statistics.fmean(values) if values else None,
                        "min": min(values) if values else None,
                        "max": max(values) if values else None, "source": source})
    return out


def table(all_rows: list[dict], target: int) -> str:
    lines = [f"| method (mean [min, max] at {target:,} env steps) | "
             + " | ".join(TASKS) + " | seeds |", "|---" * (len(TASKS) + 2) + "|"]
    for method in dict.fromkeys(r["method"] for r in all_rows):
        cells, seeds = [], set()
        for task in TASKS:
            (r,) = [r for r in all_rows if (r["method"], r["task"], r["env_steps"])
                    == (method, task, target)]
            seeds.add(r["seeds"])
            cells.append("--" if r["mean"] is None else
                         f"{r['mean']:,.0f} [{r['min']:,.0f}, {r['max']:,.0f}]")
        n = "/".join(str(s) for s in sorted(seeds))
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {n} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--simbav2", type=Path, required=True,
                    help="a clone of github.com/dojeon-ai/SimbaV2 (its results/ folder)")
    ap.add_argument("--flashsac", type=Path, required=True,
                    help="a clone of github.com/Holiday-Robot/FlashSAC (its results/ folder)")
    ap.add_argument("--out", type=Path, help="also write the rows as CSV to this file")
    args = ap.parse_args()
    all_rows = []
    for method, flag, path in SOURCES:
        text, sha = read_text(getattr(args, flag), path)
        all_rows += rows(method, text, f"github.com/{REPOSITORIES[flag]}@{sha[:12]}:{path}")
    for target in TARGETS:
        print(table(all_rows, target), end="\n\n")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(all_rows[0]))
            w.writeheader()
            w.writerows(all_rows)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
