"""DSAC-T on pixels: CarRacing's learning curve against iterations and wall time, with the
random policy's return on the same evaluation episodes.

    # train for a budget that fits here, then write the figure and the table
    python benchmarks/carracing.py --train --iterations 16000 --batch-size 64 --out docs/carracing
    # with a frame skip of 4 and other `dsact train` flags
    python benchmarks/carracing.py --train --action-repeat 4 --samples-per-iteration 4 \
        --train-args '--warmup 5000 --init-log-alpha -2.3' --env-backend envpool
    # or only analyse a run that exists
    python benchmarks/carracing.py --run-dir runs/carracing --out docs/carracing

The run's evaluations (``eval_every``, ``eval_episodes``) use the trainer's evaluation seeds;
the random policy (uniform actions in the 2-action box) is played on exactly those episodes
(same env backend, same seeds, evaluation by evaluation), so the two curves differ only in
the policy (with ``action_repeat`` > 1 the random policy holds its actions as long). Writes ``curve.png``, ``curve.csv`` and ``summary.md`` (with the command and the
machine) under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
from dsact.runs import logger
from dsact.bench import machine
from dsact.config import Config, config_from_dict
from dsact.envs import make_run_env
from dsact.evaluate import Evaluator
from dsact.sampling.vector import UniformPolicy


def read_progress(run_dir: Path) -> list[dict]:
    """progress.csv's rows (:func:`dsact.runs.logger.read_progress`), empty cells left out."""
    cols = logger.read_progress(run_dir / "progress.csv")
    return [{k: v[i] for k, v in cols.items() if not math.isnan(v[i])}
            for i in range(len(cols.get("iteration", [])))]


def random_returns(cfg: Config, iterations: list[int]) -> dict[int, np.ndarray]:
    """The random policy's returns on evaluation ``index = iteration``'s episodes."""
    rc = cfg.run
    ev = Evaluator([lambda: make_run_env(rc) for _ in range(rc.eval_episodes)],
                   rc.eval_episodes, rc.seed + 1_000_003, rc.env_id,
                   max_steps=rc.eval_max_steps or None)
    space = ev.envs[0].action_space
    act = UniformPolicy(space.low, space.high, np.random.default_rng(0))
    return {it: ev.run(act, index=int(it)) for it in iterations}


def full_episode_returns(run_dir: Path, cfg: Config, episodes: int) -> dict[str, np.ndarray]:
    """The run's final and best policies and the random policy on ``episodes`` episodes of
    the env *without* the early end (the run's action repeat and frame stack kept: the
    policy reads them), from start states no training evaluation used."""
    from dataclasses import replace

    from dsact.policy.jax_policy import load_policy

    rc = replace(cfg.run, end_without_reward=0)
    out = {}
    for name in ("final", "best", "random"):
        ev = Evaluator([lambda: make_run_env(rc) for _ in range(episodes)], episodes,
                       rc.seed + 5_000_011, rc.env_id, max_steps=rc.eval_max_steps or None)
        if name == "random":
            space = ev.envs[0].action_space
            act = UniformPolicy(space.low, space.high, np.random.default_rng(1))
        else:
            path = run_dir / f"policy_{name}.msgpack"
            if not path.exists():
                continue
            act, _ = load_policy(path)
        out[name] = ev.run(act)
        ev.close()
    return out


def plot(rows, rand, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in rows])
    wall = np.array([r["wall_s"] for r in rows]) / 60.0
    mean = np.array([r["eval_return_mean"] for r in rows])
    std = np.array([r["eval_return_std"] for r in rows])
    r_mean = np.array([rand[int(i)].mean() for i in it])
    r_std = np.array([rand[int(i)].std() for i in it])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, x, label in ((axes[0], it, "iterations"), (axes[1], wall, "wall time (minutes)")):
        ax.plot(x, mean, "o-", color="C0", label="DSAC-T (deterministic policy)")
        ax.fill_between(x, mean - std, mean + std, color="C0", alpha=0.2)
        ax.plot(x, r_mean, "s--", color="C3", label="random policy, same episodes")
        ax.fill_between(x, r_mean - r_std, r_mean + r_std, color="C3", alpha=0.15)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("evaluation return (mean +- std over episodes)")
    axes[0].legend(loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", type=Path, help="analyse this run (default: the one --train writes)")
    p.add_argument("--train", action="store_true", help="train first (dsact train --env CarRacing)")
    p.add_argument("--iterations", type=int, default=16000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--eval-every", type=int, default=2000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--env-backend", default="gymnasium")
    p.add_argument("--action-repeat", type=int, default=1, help="frames per decision (1: the paper)")
    p.add_argument("--samples-per-iteration", type=int, default=8, help="decisions per iteration")
    p.add_argument("--train-args", default="", help="more `dsact train` flags, one quoted string")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--full-episodes", type=int, default=0,
                   help="also play the final and best policies (and the random one) on this many"
                        " episodes without the run's early end (end_without_reward)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "carracing")
    args = p.parse_args(argv)
    run_dir = args.run_dir or ROOT / "runs" / "bench" / f"carracing-b{args.batch_size}"
    command = None
    if args.train:
        command = [sys.executable, "-m", "dsact", "train", "--env", "CarRacing",
                   "--seed", str(args.seed), "--batch-size", str(args.batch_size),
                   "--iterations", str(args.iterations), "--eval-every", str(args.eval_every),
                   "--eval-episodes", str(args.eval_episodes), "--env-backend", args.env_backend,
                   "--action-repeat", str(args.action_repeat),
                   "--samples-per-iteration", str(args.samples_per_iteration),
                   *args.train_args.split(),
                   "--checkpoint-every", str(max(args.eval_every, args.iterations // 4)),
                   "--out", str(run_dir.parent), "--run-name", run_dir.name, "--no-progress"]
        subprocess.run(command, check=True)
    cfg = config_from_dict(json.loads((run_dir / "config.json").read_text()))
    rows = read_progress(run_dir)
    if not rows:
        print(f"{run_dir}: no evaluation yet", file=sys.stderr)
        return 1
    rand = random_returns(cfg, [int(r["iteration"]) for r in rows])
    args.out.mkdir(parents=True, exist_ok=True)
    rc = cfg.run
    title = (f"DSAC-T on CarRacing (pixels), seed {rc.seed}, batch {rc.batch_size},"
             f" {rc.samples_per_iteration} samples/iteration, {rc.env_backend}"
             + (f", action repeat {rc.action_repeat}" if rc.action_repeat > 1 else "")
             + (f",\n{rc.frame_stack} stacked {'gray ' if rc.grayscale else ''}frames,"
                f" end after {rc.end_without_reward} frames without reward"
                if rc.end_without_reward else ""))
    plot(rows, rand, args.out / "curve.png", title)
    with open(args.out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["iteration", "env_steps", "wall_s", "dsac_t_mean", "dsac_t_std",
                    "random_mean", "random_std"])
        for r in rows:
            rr = rand[int(r["iteration"])]
            w.writerow([int(r["iteration"]), int(r["env_steps"]), r["wall_s"],
                        round(r["eval_return_mean"], 2), round(r["eval_return_std"], 2),
                        round(float(rr.mean()), 2), round(float(rr.std()), 2)])
    last = rows[-1]
    best = max(rows, key=lambda r: r["eval_return_mean"])
    all_random = np.concatenate(list(rand.values()))
    lines = [
        "# DSAC-T on CarRacing (pixels)", "",
        f"Machine: {machine()}; JAX CPU.",
        f"Run: `{run_dir}`; seed {rc.seed}; batch {rc.batch_size}; buffer {rc.buffer_size:,};"
        f" {rc.samples_per_iteration} samples/iteration; warm-up {rc.warmup:,};"
        f" action repeat {rc.action_repeat} (env steps count decisions of that many frames);"
        f" frame stack {rc.frame_stack}{' (gray)' if rc.grayscale else ''}; episodes end after"
        f" {rc.end_without_reward or 'no limit of'} frames without a positive reward;"
        f" initial log alpha {cfg.algo.init_log_alpha:g}; learning rates critic"
        f" {cfg.algo.critic_lr:g}, actor {cfg.algo.actor_lr:g};"
        f" env backend {rc.env_backend}; evaluation: {rc.eval_episodes} episodes every"
        f" {rc.eval_every:,} iterations.", "",
        "| iteration | env steps | wall (min) | DSAC-T return | random policy, same episodes |",
        "|---:|---:|---:|---:|---:|"]
    for r in rows:
        rr = rand[int(r["iteration"])]
        lines.append(f"| {int(r['iteration']):,} | {int(r['env_steps']):,} |"
                     f" {r['wall_s'] / 60:.1f} | {r['eval_return_mean']:.1f} +- "
                     f"{r['eval_return_std']:.1f} | {rr.mean():.1f} +- {rr.std():.1f} |")
    lines += ["", f"Random policy over all {all_random.size} evaluation episodes:"
              f" {all_random.mean():.1f} +- {all_random.std():.1f}.",
              f"Last evaluation: {last['eval_return_mean']:.1f}; best:"
              f" {best['eval_return_mean']:.1f} at iteration {int(best['iteration']):,};"
              f" {last['iteration'] / last['wall_s']:.2f} iterations/s overall"
              " (evaluations included).", ""]
    if args.full_episodes:
        full = full_episode_returns(run_dir, cfg, args.full_episodes)
        lines += [f"Without the early end (whole episodes: {rc.action_repeat} frames per decision"
                  f" up to the env's time limit), {args.full_episodes} episodes from start states"
                  " no evaluation above used:", ""]
        lines += [f"- {name} policy: {r.mean():.1f} +- {r.std():.1f} (min {r.min():.1f},"
                  f" max {r.max():.1f})" for name, r in full.items()]
        lines.append("")
    if command:
        lines += ["Command:", "", "```", " ".join(command[2:]).replace(str(ROOT) + "/", ""), "```"]
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
