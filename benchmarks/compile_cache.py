"""What the compilation cache saves at the start of a run: the same short `dsact train` with
an empty cache (everything compiled) and again with the cache it just filled, in rounds.

    python benchmarks/compile_cache.py --env Pendulum-v1 --protocol sample-efficient \
        --iterations 1000 --rounds 3 [--json]

Each round trains twice into fresh run directories, one process at a time: ``cold`` with a new
empty ``DSACT_COMPILATION_CACHE`` folder, then ``cached`` with that folder. Prints per round the
wall seconds and the CPU seconds (user + system, all threads) of both, and the medians of
cached / cold: the ratios come from the same rounds, so the machine's load affects both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _train(args, cache: Path, out: Path, name: str) -> tuple[float, float]:
    cmd = [sys.executable, "-m", "dsact", "train", "--env", args.env, "--protocol", args.protocol,
           "--iterations", str(args.iterations), "--eval-every", str(args.iterations),
           "--eval-episodes", "1", "--seed", "1", "--no-progress", "--no-tensorboard",
           "--out", str(out), "--run-name", name]
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(DSACT_COMPILATION_CACHE=str(cache), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--protocol", default="sample-efficient")
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    args = p.parse_args()
    rounds = []
    with tempfile.TemporaryDirectory(prefix="dsact-compile-cache-") as tmp:
        for r in range(args.rounds):
            cache = Path(tmp) / f"cache{r}"
            cold = _train(args, cache, Path(tmp) / "runs", f"cold{r}")
            cached = _train(args, cache, Path(tmp) / "runs", f"cached{r}")
            rounds.append({"cold_wall_s": cold[0], "cold_cpu_s": cold[1],
                           "cached_wall_s": cached[0], "cached_cpu_s": cached[1]})
            if not args.json:
                print(f"round {r + 1}: cold {cold[0]:.1f} s wall / {cold[1]:.1f} s CPU,"
                      f" cached {cached[0]:.1f} s wall / {cached[1]:.1f} s CPU", flush=True)
    med = lambda k: statistics.median(x[k] for x in rounds)
    res = {"env": args.env, "protocol": args.protocol, "iterations": args.iterations,
           "rounds": [{k: round(v, 2) for k, v in x.items()} for x in rounds],
           "wall_ratio": round(statistics.median(x["cached_wall_s"] / x["cold_wall_s"] for x in rounds), 3),
           "cpu_ratio": round(statistics.median(x["cached_cpu_s"] / x["cold_cpu_s"] for x in rounds), 3),
           "wall_saved_s": round(med("cold_wall_s") - med("cached_wall_s"), 2),
           "cpu_saved_s": round(med("cold_cpu_s") - med("cached_cpu_s"), 2)}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{args.env}, {args.protocol}, {args.iterations} iterations: cached / cold wall"
              f" {res['wall_ratio']} (median {res['wall_saved_s']} s saved), CPU"
              f" {res['cpu_ratio']} ({res['cpu_saved_s']} s saved)")


if __name__ == "__main__":
    main()
