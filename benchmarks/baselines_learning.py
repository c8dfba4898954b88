"""Does each baseline learn? Every algorithm on Pendulum-v1 at a small budget, paper protocol.

    python benchmarks/baselines_learning.py                    # all algorithms, ~15 min here
    python benchmarks/baselines_learning.py --algos sac td3    # a subset

Off-policy algorithms (dsac-t, sac, td3, ddpg, rac-sac) run the paper's protocol (20 samples
per iteration, warm-up 1e4) for ``--iterations`` (default 8000, = `make train`); PPO and TRPO
run their own (batches of 2000 steps) for ``--on-policy-env-steps`` env steps. Each run is a
normal run directory under ``--out``. Printed per algorithm: the mean evaluation return over
the last 5 evaluations, the uniform-random policy's mean return from the start states of the
off-policy runs' last 5 evaluations (measured in this run; each evaluation draws its own), the
fraction of the gap from random to -150 (about the best Pendulum return) that was closed, the
threshold, and PASS/FAIL.

Thresholds (what we state an algorithm must reach at this budget): off-policy >= -400 (the
swing-up is learned; DSAC-T itself targets -200), on-policy >= -1000 (clearly better than
random, ~ -1200; PPO/TRPO need millions of steps to solve Pendulum, far beyond this budget).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

OFF_POLICY = ("dsac-t", "sac", "td3", "ddpg", "rac-sac")
ON_POLICY = ("ppo", "trpo")
THRESHOLD = {**{a: -400.0 for a in OFF_POLICY}, **{a: -1000.0 for a in ON_POLICY}}
BEST = -150.0
EVAL_EVERY = 200  # off-policy runs: iterations between evaluations


def random_return(env_id: str, seed: int, indices) -> float:
    from dsact.envs import make_env
    from dsact.evaluate import Evaluator

    ev = Evaluator([lambda: make_env(env_id) for _ in range(10)], 10, seed + 1_000_003, env_id)
    rng = np.random.default_rng(0)
    env = ev.envs[0]
    low, high = env.action_space.low, env.action_space.high
    out = [ev.run(lambda obs: rng.uniform(low, high, (len(obs), len(low))).astype(np.float32),
                  index=i) for i in indices]
    ev.close()
    return float(np.mean(out))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algos", nargs="+", default=list(OFF_POLICY + ON_POLICY),
                   choices=OFF_POLICY + ON_POLICY)
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--iterations", type=int, default=8000)
    p.add_argument("--on-policy-env-steps", type=int, default=400_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="runs/baselines")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = p.parse_args()

    from dsact import registry
    from dsact.config import build_config
    from dsact.training.lifecycle import start_run

    rand = random_return(args.env, args.seed,
                         [args.iterations - EVAL_EVERY * k for k in range(5)])  # the last 5
    results = []
    for algo in args.algos:
        if registry.get(algo).on_policy:
            iters = args.on_policy_env_steps // 2000 * (10 if algo == "ppo" else 1)
            eval_every = max(1, iters // 20)
        else:
            iters, eval_every = args.iterations, EVAL_EVERY
        cfg = build_config(env_id=args.env, algo=algo, seed=args.seed, iterations=iters,
                           eval_every=eval_every, progress=False, checkpoint_every=0,
                           run_name=algo, out=args.out)
        t0 = time.perf_counter()
        trainer = start_run(cfg, Path(args.out) / algo, overwrite=True)  # a rerun replaces it
        trainer.run(iters)
        trainer.close()
        wall = time.perf_counter() - t0
        last5 = float(np.mean([r["eval_return_mean"] for r in trainer.history[-5:]]))
        res = {"algo": algo, "iterations": iters, "env_steps": trainer.env_steps,
               "wall_s": round(wall, 1), "last5_return": round(last5, 1),
               "random_return": round(rand, 1),
               "gap_closed": round((last5 - rand) / (BEST - rand), 3),
               "threshold": THRESHOLD[algo], "pass": last5 >= THRESHOLD[algo]}
        results.append(res)
        print(f"{algo:8s} {iters:6d} it {res['env_steps']:8d} steps {wall:6.0f} s  last-5"
              f" {last5:8.1f}  random {rand:8.1f}  gap closed {res['gap_closed']:.2f}"
              f"  threshold {THRESHOLD[algo]:.0f}  {'PASS' if res['pass'] else 'FAIL'}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
