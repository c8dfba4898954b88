"""dsact DSAC-T (both protocol presets) against Stable-Baselines3 SAC with its defaults.

    pip install -e '.[bench]'          # stable-baselines3 (and torch): benchmarks only
    python benchmarks/vs_sb3.py --env Pendulum-v1 --minutes 5 --eval-every-steps 2000
    python benchmarks/vs_sb3.py --env HalfCheetah-v5 --minutes 15 --eval-every-steps 10000

Runs one process at a time (never side by side, so each has the whole machine), in this
order: dsact ``paper`` preset, dsact ``sample-efficient`` preset, SB3 SAC. Each run trains
until its *training* wall clock (evaluation time excluded, for all three alike) exceeds the
budget. Every ``--eval-every-steps`` environment steps each is evaluated the same way: 10
deterministic episodes on the same start states (dsact's Evaluator, seeds seed+1000003+k).

Writes ``OUT/vs_sb3_<env>.csv`` (one row per evaluation: run, env_steps, train_wall_s,
eval_return_mean, eval_return_std) and ``OUT/vs_sb3_<env>.png`` (return against env steps
and against training seconds), and prints, for each run, the best evaluation return reached
by equal env steps and by equal wall time, and its ratio to SB3's.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RUNS = ("dsact-paper", "dsact-sample-efficient", "sb3-sac")
EVAL_EPISODES = 10


def _evaluator(env_id: str, seed: int):
    from dsact.envs import make_env
    from dsact.evaluate import Evaluator
    return Evaluator([lambda: make_env(env_id) for _ in range(EVAL_EPISODES)], EVAL_EPISODES,
                     seed + 1_000_003, env_id)


def _parse_sets(pairs: list[str]) -> dict:
    """``KEY=VALUE`` overrides for dsact's config (values parsed as JSON, else strings)."""
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def run_dsact(env_id: str, protocol: str, seed: int, budget_s: float, every: int, out: Path,
              overrides: dict | None = None):
    from dsact.config import build_config
    from dsact.train import Trainer

    spi = 20 if protocol == "paper" else 1
    if every % spi:
        raise SystemExit(f"--eval-every-steps must be a multiple of {spi}")
    cfg = build_config(env_id=env_id, protocol=protocol, seed=seed, iterations=10**9,
                       eval_every=every // spi, eval_episodes=EVAL_EPISODES, progress=False,
                       tensorboard=False, checkpoint_every=0, **(overrides or {}))
    trainer = Trainer(cfg, out / f"run-{protocol}", mode="overwrite")  # a rerun replaces it
    start = time.perf_counter()
    rows = []

    def callback(info):
        if "eval_return_mean" in info:
            rows.append({"env_steps": info["env_steps"],
                         "train_wall_s": round(info["wall_s"] - info["eval_s"], 2),
                         "eval_return_mean": info["eval_return_mean"],
                         "eval_return_std": info["eval_return_std"]})
            print(f"  {protocol}: {info['env_steps']} steps, {rows[-1]['train_wall_s']:.0f} s,"
                  f" return {info['eval_return_mean']:.1f}", flush=True)
        return time.perf_counter() - start - trainer.eval_s < budget_s

    trainer.run(10**9, callback)
    trainer.close()
    return rows


def run_sb3(env_id: str, seed: int, budget_s: float, every: int):
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    evaluator = _evaluator(env_id, seed)
    model = SAC("MlpPolicy", gym.make(env_id), seed=seed, verbose=0)  # SB3's defaults
    rows = []

    class Budget(BaseCallback):
        def _on_training_start(self):
            self.start, self.eval_s = time.perf_counter(), 0.0

        def _on_step(self):
            if self.num_timesteps % every == 0:
                t = time.perf_counter()
                train_wall = t - self.start - self.eval_s
                returns = evaluator.run(lambda obs: model.predict(obs, deterministic=True)[0])
                self.eval_s += time.perf_counter() - t
                rows.append({"env_steps": self.num_timesteps, "train_wall_s": round(train_wall, 2),
                             "eval_return_mean": float(returns.mean()),
                             "eval_return_std": float(returns.std())})
                print(f"  sb3-sac: {self.num_timesteps} steps, {rows[-1]['train_wall_s']:.0f} s,"
                      f" return {returns.mean():.1f}", flush=True)
            return time.perf_counter() - self.start - self.eval_s < budget_s

    model.learn(total_timesteps=10**9, callback=Budget())
    return rows


def _one(args) -> None:
    """Child process: one run, rows as JSON on the last line of stdout."""
    out = Path(args.out)
    if args.one == "sb3-sac":
        rows = run_sb3(args.env, args.seed, args.minutes * 60, args.eval_every_steps)
    else:
        protocol = args.one.removeprefix("dsact-")
        rows = run_dsact(args.env, protocol, args.seed, args.minutes * 60,
                         args.eval_every_steps, out / f"vs_sb3_{args.env}", _parse_sets(args.set))
    print("ROWS " + json.dumps(rows), flush=True)


def _best_by(rows, key, limit):
    vals = [r["eval_return_mean"] for r in rows if r[key] <= limit]
    return max(vals) if vals else float("nan")


def _first_reaching(rows, target):
    for r in rows:
        if r["eval_return_mean"] >= target:
            return r
    return None


def summarise(all_rows: dict[str, list[dict]], target: float | None) -> list[str]:
    """Best return by equal env steps and by equal wall time (the smallest budget any run
    reached), and the env steps and seconds each needed to reach ``target``, with SB3's
    over dsact's as the speed-up (> 1: dsact is faster)."""
    steps = min(max(r["env_steps"] for r in rows) for rows in all_rows.values())
    wall = min(max(r["train_wall_s"] for r in rows) for rows in all_rows.values())
    ref = _first_reaching(all_rows.get("sb3-sac", []), target) if target is not None else None
    tgt = "--" if target is None else f"{target:g}"
    lines = [f"| run | env steps done | best return by {steps} env steps | best return by"
             f" {wall:.0f} s | env steps to {tgt} | seconds to {tgt} | speed-up vs SB3"
             " (steps, seconds) |", "|---|---|---|---|---|---|---|"]
    for name, rows in all_rows.items():
        bs, bw = _best_by(rows, "env_steps", steps), _best_by(rows, "train_wall_s", wall)
        hit = _first_reaching(rows, target) if target is not None else None
        to_s = "not reached" if hit is None else f"{hit['env_steps']}"
        to_w = "not reached" if hit is None else f"{hit['train_wall_s']:.0f}"
        speed = "--"
        if hit is not None and ref is not None and name != "sb3-sac":
            speed = (f"{ref['env_steps'] / hit['env_steps']:.2f}x,"
                     f" {ref['train_wall_s'] / max(hit['train_wall_s'], 1e-9):.2f}x")
        lines.append(f"| {name} | {rows[-1]['env_steps']} | {bs:.1f} | {bw:.1f} | {to_s} |"
                     f" {to_w} | {speed} |")
    return lines


def plot(all_rows, env_id: str, path: Path, minutes: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, rows in all_rows.items():
        for ax, key in zip(axes, ("env_steps", "train_wall_s")):
            ax.plot([r[key] for r in rows], [r["eval_return_mean"] for r in rows], label=name)
    axes[0].set_xlabel("environment steps (log scale)")
    axes[0].set_xscale("log")
    axes[1].set_xlabel("training wall-clock seconds (evaluation excluded)")
    for ax in axes:
        ax.set_ylabel("evaluation return (10 episodes)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"{env_id}: dsact DSAC-T vs SB3 SAC, {minutes:g} min each, one process at a"
                 " time, 2-core CPU")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--minutes", type=float, default=5.0, help="training budget per run")
    p.add_argument("--eval-every-steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="docs/benchmarks")
    p.add_argument("--runs", nargs="+", default=list(RUNS), choices=RUNS)
    p.add_argument("--target", type=float, default=None,
                   help="a return to report env steps / seconds to (e.g. -200 for Pendulum)")
    p.add_argument("--summarise-only", action="store_true",
                   help="re-read OUT/vs_sb3_<env>.csv and rewrite the table and figure")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="dsact config overrides for the dsact runs (e.g. warmup=1000)")
    p.add_argument("--merge", action="store_true",
                   help="keep the rows of runs not in --runs from the existing CSV")
    p.add_argument("--one", choices=RUNS, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.minutes <= 0 or args.eval_every_steps < 20:
        p.error("--minutes must be positive and --eval-every-steps at least 20")
    if args.one:
        return _one(args)
    if "sb3-sac" in args.runs:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            p.error("stable-baselines3 is not installed: pip install -e '.[bench]'")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"vs_sb3_{args.env}"
    all_rows = {}
    if args.summarise_only or args.merge:
        with open(f"{stem}.csv", newline="") as f:
            for r in csv.DictReader(f):
                all_rows.setdefault(r["run"], []).append(
                    {"env_steps": int(r["env_steps"]), "train_wall_s": float(r["train_wall_s"]),
                     "eval_return_mean": float(r["eval_return_mean"]),
                     "eval_return_std": float(r["eval_return_std"])})
        if args.summarise_only:
            args.runs = []
        for name in args.runs:
            all_rows.pop(name, None)
    for name in args.runs:
        print(f"{name} on {args.env}, {args.minutes:g} min", flush=True)
        cmd = [sys.executable, __file__, "--one", name, "--env", args.env, "--minutes",
               str(args.minutes), "--eval-every-steps", str(args.eval_every_steps),
               "--seed", str(args.seed), "--out", str(out), "--set", *args.set]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "MPLBACKEND": "Agg"})
        lines = proc.stdout.splitlines()
        for line in lines:
            if not line.startswith("ROWS "):
                print(line)
        if proc.returncode != 0 or not lines or not lines[-1].startswith("ROWS "):
            raise SystemExit(f"{name} failed (exit {proc.returncode})")
        all_rows[name] = json.loads(lines[-1][5:])
    all_rows = {k: all_rows[k] for k in RUNS if k in all_rows}
    with open(f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["run", "env_steps", "train_wall_s", "eval_return_mean",
                               "eval_return_std"])
        w.writeheader()
        for name, rows in all_rows.items():
            for r in rows:
                w.writerow({"run": name, **r})
    plot(all_rows, args.env, Path(f"{stem}.png"), args.minutes)
    summary = summarise(all_rows, args.target)
    text = "\n".join(summary)
    Path(f"{stem}.md").write_text(text + "\n")
    print(text)
    print(f"wrote {stem}.csv, {stem}.png, {stem}.md")


if __name__ == "__main__":
    main()
