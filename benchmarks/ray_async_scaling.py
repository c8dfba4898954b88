"""Sampling at scale, shown where the cores are few: env steps/s and updates/s against the
number of Ray samplers, synchronous (``--sampler ray``) and asynchronous (``--sampler
ray-async``), on an env whose step costs wall time and no CPU.

    python benchmarks/ray_async_scaling.py [--samplers 1 2 4 8 16] [--seconds 20]
        [--modes ray ray-async] [--ratios paper sample-efficient] [--json FILE]

The env is ``dsact/SlowPendulum-v1``: Pendulum-v1 whose every step sleeps to 10 ms (a 100 Hz
simulator or robot), so one sampler gives at most 100 env steps/s whatever the machine, and N
samplers N x 100 until the learner is the limit. Each run trains DSAC-T with the protocol
named by the ratio (``paper``: 1 update per 20 env steps; ``sample-efficient``: 1 update per
env step; both with the paper's 3 x 256 GELU networks), one env per sampler; an iteration
holds 5 env steps per sampler where the ratio allows (paper: max(20, 5 N) env steps and a
twentieth as many updates; sample-efficient: N of each). After the warm-up and the first
updates' compilation (the first 5 s are left out) it is timed for ``--seconds``.

Printed per run: env steps/s, updates/s, the measured updates per env step against the
configured one, the mean policy lag (async), and the model's prediction

    env steps/s = min(N x s1, u_max / ratio, cores / c1)

with s1 the one-sampler env steps/s of the same mode, u_max the learner's updates/s when it
never waits (here: the highest updates/s any run of that ratio reached, a lower bound) and c1
the CPU seconds the whole machine spends per env step with one sampler (samplers, learner,
Ray; from /proc/stat over the timed window): the cores run out before the samplers do.
One local Ray is started with N + 1 logical CPUs (the samplers sleep, so 16 of them fit on 2
cores); ``steal_fraction`` is recorded for every run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from dsact.bench import cpu_ticks, machine, steal_fraction
from dsact.config import build_config
from dsact.training.lifecycle import start_run

ENV = "dsact/SlowPendulum-v1"
SKIP_S = 5.0


def iteration_shape(ratio: str, n: int) -> dict:
    if ratio == "paper":
        samples = max(20, 5 * n)
        samples = math.ceil(samples / math.lcm(20, n)) * math.lcm(20, n)
        return dict(samples_per_iteration=samples, updates_per_iteration=samples // 20)
    return dict(samples_per_iteration=n, updates_per_iteration=n)


def run_one(mode: str, ratio: str, n: int, seconds: float, out: Path) -> dict:
    shape = iteration_shape(ratio, n)
    cfg = build_config(
        env_id=ENV, protocol=ratio, seed=1, sampler=mode, num_samplers=n, num_envs=n,
        warmup=max(500, shape["samples_per_iteration"]), eval_every=10**9, eval_episodes=1,
        checkpoint_every=0, progress=False, tensorboard=False, iterations=10**8, **shape)
    marks, busy = [], []

    def clock(info):
        marks.append((time.perf_counter(), info["iteration"], info["env_steps"]))
        elapsed = marks[-1][0] - marks[0][0]
        if (elapsed >= SKIP_S and not busy) or elapsed >= SKIP_S + seconds:
            busy.append((marks[-1][0], busy_ticks()))
        return elapsed < SKIP_S + seconds

    trainer = start_run(cfg, out / f"{mode}_{ratio}_{n}")
    ticks = cpu_ticks()
    try:
        trainer.run(10**8, callback=clock)
    except Exception:
        trainer.close()
        raise
    steal = steal_fraction(ticks, cpu_ticks())
    sampler = trainer.sampler
    lag = float("nan")
    if mode == "ray-async":
        lags = sampler.pop_row_metrics()
        lag = lags["policy_lag_mean"]
    trainer.close()
    start = next(m for m in marks if m[0] - marks[0][0] >= SKIP_S)
    (t0, b0), (t1, b1) = busy[0], busy[-1]
    hz = os.sysconf("SC_CLK_TCK")
    busy_cores = (b1 - b0) / hz / (t1 - t0)
    end = marks[-1]
    dt = end[0] - start[0]
    k = shape["updates_per_iteration"]
    steps_s = (end[2] - start[2]) / dt
    updates_s = (end[1] - start[1]) * k / dt
    return {"mode": mode, "ratio": ratio, "samplers": n, **shape, "seconds": round(dt, 1),
            "env_steps_per_s": round(steps_s, 1), "updates_per_s": round(updates_s, 1),
            "updates_per_env_step": round(updates_s / steps_s, 4) if steps_s else None,
            "configured": round(k / shape["samples_per_iteration"], 4),
            "policy_lag_mean": None if math.isnan(lag) else round(lag, 2),
            "busy_cores": round(busy_cores, 2),
            "cpu_ms_per_env_step": round(1e3 * busy_cores / steps_s, 3) if steps_s else None,
            "steal_fraction": steal}


def busy_ticks() -> int:
    """CPU ticks the whole machine spent busy since boot (/proc/stat: user, nice, system,
    irq, softirq; idle, iowait and steal left out)."""
    with open("/proc/stat") as f:
        t = [int(x) for x in f.readline().split()[1:9]]
    return t[0] + t[1] + t[2] + t[5] + t[6]


def add_model(rows: list[dict], cores: int) -> None:
    """The model's env steps/s beside each row (see the module docstring)."""
    for r in rows:
        one = [x for x in rows if x["mode"] == r["mode"] and x["ratio"] == r["ratio"]
               and x["samplers"] == 1]
        if not one:
            continue
        s1, c1 = one[0]["env_steps_per_s"], one[0]["cpu_ms_per_env_step"] / 1e3
        u_max = max(x["updates_per_s"] for x in rows if x["ratio"] == r["ratio"])
        r["model_env_steps_per_s"] = round(
            min(r["samplers"] * s1, u_max / r["configured"], cores / c1), 1)


def table(rows: list[dict]) -> str:
    head = ("| mode | ratio | samplers | env steps/s | model | updates/s | updates per env step"
            " (configured) | policy lag | busy cores | CPU ms per env step | steal |\n"
            "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        lag = "" if r["policy_lag_mean"] is None else f"{r['policy_lag_mean']:.1f}"
        lines.append(
            f"| {r['mode']} | {r['ratio']} | {r['samplers']} | {r['env_steps_per_s']:.0f} |"
            f" {r.get('model_env_steps_per_s', float('nan')):.0f} | {r['updates_per_s']:.1f} |"
            f" {r['updates_per_env_step']:.4f} ({r['configured']:.4f}) | {lag} |"
            f" {r['busy_cores']:.2f} | {r['cpu_ms_per_env_step']:.2f} | {r['steal_fraction']} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samplers", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--modes", nargs="+", default=["ray", "ray-async"],
                   choices=["ray", "ray-async"])
    p.add_argument("--ratios", nargs="+", default=["paper", "sample-efficient"],
                   choices=["paper", "sample-efficient"])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--json", type=Path, help="write the rows and the machine here")
    args = p.parse_args()

    import ray
    ray.init(num_cpus=max(args.samplers) + 1, include_dashboard=False, logging_level="error")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for ratio in args.ratios:
            for mode in args.modes:
                for n in args.samplers:
                    rows.append(run_one(mode, ratio, n, args.seconds, Path(tmp)))
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    ray.shutdown()
    add_model(rows, len(os.sched_getaffinity(0)))
    print(f"machine: {machine()}; env {ENV} (10 ms per step); {args.seconds:g} s per run")
    print(table(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine(), "env": ENV,
                                         "seconds": args.seconds, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
