"""Env steps per second with gymnasium and with EnvPool, measured in one run, and how the
two backends' CarRacing compare (observation layout, reward scale).

    python benchmarks/env_backends.py [--tasks CarRacing Humanoid HalfCheetah ...]
                                      [--seconds 5] [--json]

Per task: random actions from the same generator, one env, alternating the backends in
short rounds (so a noisy machine slows both alike); prints steps/s of each and the ratio
envpool / gymnasium. For CarRacing also: both backends' first frames after a seeded reset
(shape, dtype, mean pixel), and the per-step reward under one fixed action sequence (gas 0.3,
no steering) over ``--episodes`` episodes each: -0.1 per frame plus 1000/N per new track
tile in both, but the tracks differ (each backend draws its own for a seed).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from dsact.bench import machine
from dsact.envs import make_env
from dsact.envs.tasks import resolve_task


def steps_per_s(env, seconds: float, rng) -> float:
    env.reset(seed=0)
    low, high = env.action_space.low, env.action_space.high
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, terminated, truncated, _ = env.step(rng.uniform(low, high).astype(np.float32))
        n += 1
        if terminated or truncated:
            env.reset()
    return n / (time.perf_counter() - t0)


def compare_speed(env_id: str, seconds: float, rounds: int = 3) -> dict:
    envs = {b: make_env(env_id, b) for b in ("gymnasium", "envpool")}
    rates = {b: [] for b in envs}
    for _ in range(rounds):
        for b, env in envs.items():
            rates[b].append(steps_per_s(env, seconds / rounds, np.random.default_rng(0)))
    for env in envs.values():
        env.close()
    g, e = float(np.median(rates["gymnasium"])), float(np.median(rates["envpool"]))
    return {"env_id": env_id, "gymnasium_steps_s": round(g, 1), "envpool_steps_s": round(e, 1),
            "envpool_over_gymnasium": round(e / g, 2)}


def car_racing_layout(episodes: int) -> dict:
    out = {}
    for b in ("gymnasium", "envpool"):
        env = make_env("dsact/CarRacing-2action-v3", b)
        first, _ = env.reset(seed=1)
        rewards, returns = [], []
        for ep in range(episodes):
            env.reset(seed=100 + ep)
            total = 0.0
            for _ in range(1000):
                _, r, terminated, truncated, _ = env.step(np.array([0.0, 0.3], np.float32))
                rewards.append(r)
                total += r
                if terminated or truncated:
                    break
            returns.append(total)
        env.close()
        out[b] = {"obs_shape": list(first.shape), "obs_dtype": str(first.dtype),
                  "first_frame_mean_pixel": round(float(first.mean()), 2),
                  "median_step_reward": round(float(np.median(rewards)), 4),
                  "max_step_reward": round(float(np.max(rewards)), 3),
                  "straight_gas_return_mean": round(float(np.mean(returns)), 1)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["CarRacing", "Humanoid", "HalfCheetah", "Hopper",
                                                   "BipedalWalker"])
    p.add_argument("--seconds", type=float, default=6.0, help="per task and backend")
    p.add_argument("--episodes", type=int, default=3, help="CarRacing layout episodes")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = [compare_speed(resolve_task(t).env_id, args.seconds) for t in args.tasks]
    res = {"machine": machine(), "rows": rows}
    if "CarRacing" in args.tasks:
        res["car_racing"] = car_racing_layout(args.episodes)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{'env':30s} {'gymnasium/s':>12s} {'envpool/s':>12s} {'ratio':>7s}")
    for r in rows:
        print(f"{r['env_id']:30s} {r['gymnasium_steps_s']:12.1f} {r['envpool_steps_s']:12.1f}"
              f" {r['envpool_over_gymnasium']:7.2f}")
    if "car_racing" in res:
        for b, d in res["car_racing"].items():
            print(f"CarRacing {b}: {d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
