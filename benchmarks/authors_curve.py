"""dsact's paper protocol beside the authors' DSAC-T code, iteration by iteration, on the same
task and seeds: the learning curves and the temperature alpha of each setting of dsact and of
the authors' own run.

The authors' code (github.com/Jingliang-Duan/DSAC-v2) is an external subject, as SB3 is for
peers.py: it is never vendored. Give the path to a checkout of it and a Python that has torch,
numpy, pandas, gymnasium[mujoco] and tensorboard (which their trainer's modules import):

    python -m venv /tmp/authors && /tmp/authors/bin/pip install torch numpy pandas \\
        "gymnasium[mujoco]" tensorboard
    git clone https://github.com/Jingliang-Duan/DSAC-v2 /tmp/DSAC-v2
    python benchmarks/authors_curve.py --checkout /tmp/DSAC-v2 --authors-python \\
        /tmp/authors/bin/python --env InvertedDoublePendulum-v5 --seeds 12345 22345 32345 \\
        --iterations 20000 --eval-every 1000 --out docs/benchmarks/authors

Their code was written for gym 0.23 and mujoco-py; it runs here unchanged on gymnasium through
:func:`install_gym_shim`, a ``gym`` module with the 0.23 interface (``step`` returns ``done``
with ``info["TimeLimit.truncated"]`` at the time limit, ``env.seed`` seeds the next reset) over
the gymnasium env of the same id dsact trains on (and, on NumPy 2, the aliases ``np.float_``
and ``np.complex_`` their code names). Their run is their MuJoCo example script
(``example_train/dsacv2_mlp_mujoco_offserial.py``: the paper's networks, learning rates, 20
samples per iteration after 10,000 random ones) with the task, seed, iterations and evaluation
interval set; their evaluator plays its 10 episodes, dsact's its own 10 (different start
states of the same task). Their iteration ``i`` evaluates after ``i + 1`` updates; the table
lists both by updates done, rounded to the evaluation interval.

dsact runs once per setting of :data:`SETTINGS` (by default ``authors``, the paper protocol
as shipped, and ``paper-text``) with ``dsact train``.
A run whose files are complete is kept, so an interrupted benchmark resumes where it stopped.
Writes OUT/authors_curve_<env>.csv (run, seed, updates, env_steps, eval_return, alpha), .png
(mean over seeds with the min-max band: return and alpha against updates) and .md (the table of
:func:`summarise`).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import runpy
import subprocess
import sys
import time
import types
from pathlib import Path

#: dsact's settings compared with the authors' run: name -> dsact train flags (each explicit,
#: so that a change of the protocol's defaults does not change a setting). ``authors``: the
#: authors' code's critic loss and initial temperature (the paper protocol's defaults);
#: ``paper-text``: the paper's equation (8) and alpha = 1; the last two change one of them.
SETTINGS = {
    "authors": ["--critic-loss", "official-2025", "--init-log-alpha", "1.0"],
    "paper-text": ["--critic-loss", "paper", "--init-log-alpha", "0"],
    "paper-loss-alpha-e": ["--critic-loss", "paper", "--init-log-alpha", "1.0"],
    "authors-loss-alpha-1": ["--critic-loss", "official-2025", "--init-log-alpha", "0"],
}
DEFAULT_SETTINGS = ("authors", "paper-text")
AUTHORS = "authors-code"
FIELDS = ("run", "seed", "updates", "env_steps", "eval_return", "alpha")
SCRIPT = "example_train/dsacv2_mlp_mujoco_offserial.py"
ENV_MODULE = "gym_dsact"  # the env name their create_env imports (as ENV_MODULE + "_data")


# --- the authors' side: gym 0.23's interface over gymnasium -----------------------------------

def install_gym_shim(env_id: str) -> types.ModuleType:
    """Install a ``gym`` module with gym 0.23's interface over gymnasium, and the env module
    their ``create_env`` imports (``gym_dsact_data``: ``env_id`` made through it)."""
    import typing

    import gymnasium

    class Wrapper:
        """gym 0.23's Wrapper: forwards step/reset/seed/render/close and public attributes."""

        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            if name.startswith("_") or name == "env":
                raise AttributeError(name)
            return getattr(self.env, name)

        def step(self, action):
            return self.env.step(action)

        def reset(self, **kwargs):
            return self.env.reset(**kwargs)

        def seed(self, seed=None):
            return self.env.seed(seed)

        def render(self, *args, **kwargs):
            return self.env.render(*args, **kwargs)

        def close(self):
            return self.env.close()

        @property
        def unwrapped(self):
            return self.env.unwrapped

    class OldApi(Wrapper):
        """A gymnasium env as gym 0.23's ``make`` returned one: ``done`` ends the episode at a
        termination or the time limit, ``info["TimeLimit.truncated"]`` tells the limit (True
        only when the limit ended an episode that had not terminated), ``seed`` applies to the
        next reset."""

        def __init__(self, env):
            super().__init__(env)
            self._seed = None

        def __getattr__(self, name):
            if name.startswith("_") or name == "env":
                raise AttributeError(name)
            return getattr(self.env.unwrapped, name)

        @property
        def observation_space(self):
            return self.env.observation_space

        @property
        def action_space(self):
            return self.env.action_space

        def seed(self, seed=None):
            self._seed = seed
            return [seed]

        def reset(self, **kwargs):
            if self._seed is not None:
                kwargs.setdefault("seed", self._seed)
                self._seed = None
            return self.env.reset(**kwargs)

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            info = dict(info)
            if truncated:
                info["TimeLimit.truncated"] = not terminated
            return obs, float(reward), bool(terminated or truncated), info

    class TimeLimit(Wrapper):
        """gym 0.23's TimeLimit, for wrappers that add one."""

        def __init__(self, env, max_episode_steps=None):
            super().__init__(env)
            self._max_episode_steps = max_episode_steps
            self._elapsed_steps = 0

        def step(self, action):
            obs, reward, done, info = self.env.step(action)
            self._elapsed_steps += 1
            if self._elapsed_steps >= self._max_episode_steps:
                info["TimeLimit.truncated"] = not done
                done = True
            return obs, reward, done, info

        def reset(self, **kwargs):
            self._elapsed_steps = 0
            return self.env.reset(**kwargs)

    gym = types.ModuleType("gym")
    core = types.ModuleType("gym.core")
    wrappers = types.ModuleType("gym.wrappers")
    time_limit = types.ModuleType("gym.wrappers.time_limit")
    core.ObsType, core.ActType = typing.TypeVar("ObsType"), typing.TypeVar("ActType")
    core.Wrapper = Wrapper
    time_limit.TimeLimit = TimeLimit
    wrappers.TimeLimit, wrappers.time_limit = TimeLimit, time_limit
    gym.core, gym.wrappers, gym.Wrapper, gym.spaces = core, wrappers, Wrapper, gymnasium.spaces
    gym.make = lambda id, **kwargs: OldApi(gymnasium.make(id, **kwargs))
    data = types.ModuleType(ENV_MODULE + "_data")
    data.env_creator = lambda **kwargs: gym.make(env_id)
    sys.modules.update({"gym": gym, "gym.core": core, "gym.wrappers": wrappers,
                        "gym.wrappers.time_limit": time_limit, data.__name__: data})
    return gym


def run_authors(checkout: Path, env_id: str, seed: int, iterations: int, eval_every: int,
                out_csv: Path) -> None:
    """Train with the authors' MuJoCo example script, writing one row per evaluation to
    ``out_csv`` as it goes (their evaluator's mean return and their alpha)."""
    import numpy as np

    install_gym_shim(env_id)
    for old, new in (("float_", np.float64), ("complex_", np.complex128)):  # gone in NumPy 2
        if old not in np.__dict__:
            setattr(np, old, new)
    checkout = checkout.resolve()
    sys.path[:0] = [str(checkout), str(checkout / "utils"), str(checkout / "training")]
    import training.evaluator as evaluator
    import utils.tensorboard_setup as tensorboard_setup

    tensorboard_setup.save_tb_to_csv = lambda *args, **kwargs: None  # their CSVs: not needed
    original = evaluator.Evaluator.run_evaluation
    warmup, per_iteration = 10_000, 20
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with open(out_csv, "w", newline="") as f:
        csv.writer(f).writerow(FIELDS)

    def run_evaluation(self, iteration):
        value = original(self, iteration)
        updates = iteration + 1
        alpha = float(self.networks.log_alpha.detach().exp())
        with open(out_csv, "a", newline="") as f:
            csv.writer(f).writerow([AUTHORS, seed, updates, warmup + per_iteration * updates,
                                    float(value), alpha])
        return value

    evaluator.Evaluator.run_evaluation = run_evaluation
    folder = out_csv.with_suffix("")
    sys.argv = [SCRIPT, "--env_id", ENV_MODULE, "--seed", str(seed),
                "--max_iteration", str(iterations + 1), "--eval_interval", str(eval_every),
                "--save_folder", str(folder), "--apprfunc_save_interval", str(10 * iterations),
                "--log_save_interval", str(eval_every)]
    runpy.run_path(str(checkout / SCRIPT), run_name="__main__")


# --- dsact's side -----------------------------------------------------------------------------

def dsact_rows(run_dir: Path, setting: str, seed: int) -> list[dict]:
    """The evaluation rows of a dsact run directory's progress.csv."""
    out = []
    with open(run_dir / "progress.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row.get("eval_return_mean") not in (None, ""):
                out.append(dict(run=f"dsact-{setting}", seed=seed, updates=int(row["iteration"]),
                                env_steps=int(row["env_steps"]),
                                eval_return=float(row["eval_return_mean"]),
                                alpha=float(row["alpha"]) if row.get("alpha") else math.nan))
    return out


def complete(rows: list[dict], iterations: int) -> bool:
    return bool(rows) and max(r["updates"] for r in rows) >= iterations


def run_dsact(env_id: str, setting: str, seed: int, iterations: int, eval_every: int,
              runs: Path) -> list[dict]:
    name = f"{setting}-{seed}"
    if (runs / name / "progress.csv").exists():
        rows = dsact_rows(runs / name, setting, seed)
        if complete(rows, iterations):
            return rows
    dsact = Path(sys.executable).with_name("dsact")
    subprocess.run([str(dsact), "train", "--env", env_id, "--protocol", "paper",
                    "--seed", str(seed), "--iterations", str(iterations),
                    "--eval-every", str(eval_every), "--eval-episodes", "10",
                    *SETTINGS[setting], "--out", str(runs), "--run-name", name, "--overwrite"],
                   check=True)
    return dsact_rows(runs / name, setting, seed)


# --- tables and figures -----------------------------------------------------------------------

def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [dict(run=r["run"], seed=int(r["seed"]), updates=int(r["updates"]),
                     env_steps=int(r["env_steps"]), eval_return=float(r["eval_return"]),
                     alpha=float(r["alpha"])) for r in csv.DictReader(f)]


def write_rows(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        w.writerows(rows)


def by_point(rows: list[dict], eval_every: int) -> dict[str, dict[int, list[dict]]]:
    """run -> evaluation point (updates rounded to the interval) -> the seeds' rows."""
    out: dict[str, dict[int, list[dict]]] = {}
    for r in rows:
        point = int(round(r["updates"] / eval_every)) * eval_every
        out.setdefault(r["run"], {}).setdefault(point, []).append(r)
    return out


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def summarise(rows: list[dict], eval_every: int, every: int = 2) -> list[str]:
    """A markdown table: at every ``every``-th evaluation point, each run's mean return over
    seeds (alpha in brackets), then each run's final and best return per seed."""
    points = by_point(rows, eval_every)
    runs = sorted(points, key=lambda r: (r != AUTHORS, r))
    seeds = sorted({r["seed"] for r in rows})
    lines = [f"Mean evaluation return over seeds {', '.join(map(str, seeds))} (alpha in"
             " brackets), by updates done", "",
             "| updates | " + " | ".join(runs) + " |", "|---" * (len(runs) + 1) + "|"]
    all_points = sorted({p for run in points.values() for p in run})
    for i, p in enumerate(all_points):
        if i % every and i != len(all_points) - 1:
            continue
        cells = []
        for run in runs:
            got = points[run].get(p)
            few = f" [{len(got)} seed{'s' if len(got) > 1 else ''}]" if got and len(got) < len(
                seeds) else ""
            cells.append(f"{_mean([r['eval_return'] for r in got]):,.0f}"
                         f" ({_mean([r['alpha'] for r in got]):.2f}){few}" if got else "")
        lines.append(f"| {p:,} | " + " | ".join(cells) + " |")
    last = max(r["updates"] for r in rows)
    lines += ["", "Per seed: final evaluation return / best evaluation return (a run stopped"
              " early: the updates it reached)", "",
              "| run | " + " | ".join(map(str, seeds)) + " |", "|---" * (len(seeds) + 1) + "|"]
    for run in runs:
        cells = []
        for s in seeds:
            mine = sorted((r for r in rows if r["run"] == run and r["seed"] == s),
                          key=lambda r: r["updates"])
            early = (f" (to {mine[-1]['updates']:,})"
                     if mine and mine[-1]["updates"] < last - eval_every // 2 else "")
            cells.append(f"{mine[-1]['eval_return']:,.0f} / "
                         f"{max(r['eval_return'] for r in mine):,.0f}{early}" if mine else "")
        lines.append(f"| {run} | " + " | ".join(cells) + " |")
    return lines


def plot(rows: list[dict], eval_every: int, env_id: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = by_point(rows, eval_every)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for run in sorted(points, key=lambda r: (r != AUTHORS, r)):
        xs = sorted(points[run])
        for ax, key in zip(axes, ("eval_return", "alpha")):
            values = [[r[key] for r in points[run][x]] for x in xs]
            line, = ax.plot(xs, [_mean(v) for v in values], label=run)
            ax.fill_between(xs, [min(v) for v in values], [max(v) for v in values],
                            color=line.get_color(), alpha=0.15)
    axes[0].set_ylabel("evaluation return")
    axes[1].set_ylabel("alpha")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("updates (one per iteration, 20 env steps each)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"{env_id}: paper protocol, mean over seeds, min-max band")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkout", type=Path, help="a checkout of the authors' DSAC-v2 code")
    p.add_argument("--authors-python", default=None,
                   help="the Python that runs their code (torch, numpy, gymnasium[mujoco])")
    p.add_argument("--env", default="InvertedDoublePendulum-v5")
    p.add_argument("--seeds", type=int, nargs="+", default=[12345, 22345, 32345])
    p.add_argument("--iterations", type=int, default=20_000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--out", type=Path, default=Path("authors-curve"))
    p.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS),
                   choices=list(SETTINGS), help="dsact's settings to run (default: %(default)s)")
    p.add_argument("--no-authors", action="store_true",
                   help="do not run the authors' code: read the rows its runs left in OUT"
                        " (complete or not)")
    p.add_argument("--summarise-only", action="store_true",
                   help="rebuild the table and figure from OUT's CSV")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    p.add_argument("--worker-csv", type=Path, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        run_authors(a.checkout, a.env, a.seed, a.iterations, a.eval_every, a.worker_csv)
        return
    stem = a.out / f"authors_curve_{a.env.replace('/', '_')}"
    a.out.mkdir(parents=True, exist_ok=True)
    if not a.summarise_only:
        if not a.no_authors and (a.checkout is None or a.authors_python is None):
            p.error("--checkout and --authors-python are needed to run the authors' code"
                    " (or --no-authors, or --summarise-only)")
        if not a.no_authors and not (a.checkout / SCRIPT).exists():
            p.error(f"{a.checkout} is not a checkout of the authors' code: no {SCRIPT}")
        csv_path = stem.with_suffix(".csv")
        rows = read_rows(csv_path) if csv_path.exists() else []
        for seed in a.seeds:
            for setting in a.settings:
                mine_rows = run_dsact(a.env, setting, seed, a.iterations, a.eval_every,
                                      a.out / "runs")
                rows = [r for r in rows if (r["run"], r["seed"]) != (f"dsact-{setting}", seed)]
                rows += mine_rows
                write_rows(rows, csv_path)
            mine = a.out / "runs" / f"{AUTHORS}-{seed}.csv"
            if a.no_authors and not mine.exists():
                continue
            if not a.no_authors and not (mine.exists() and complete(read_rows(mine),
                                                                    a.iterations)):
                started = time.time()
                subprocess.run([a.authors_python, __file__, "--worker", "--checkout",
                                str(a.checkout), "--env", a.env, "--seed", str(seed),
                                "--iterations", str(a.iterations), "--eval-every",
                                str(a.eval_every), "--worker-csv", str(mine)],
                               check=True, env={**os.environ, "PYTHONPATH": ""})
                print(f"authors' code, seed {seed}: {time.time() - started:.0f} s")
            rows = [r for r in rows if (r["run"], r["seed"]) != (AUTHORS, seed)]
            rows += read_rows(mine)
            write_rows(rows, csv_path)
    rows = read_rows(stem.with_suffix(".csv"))
    lines = summarise(rows, a.eval_every)
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    plot(rows, a.eval_every, a.env, stem.with_suffix(".png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
