"""What evaluating on a Ray actor (``--evaluator ray``) costs or saves against evaluating in the
driver, for the same run.

    python benchmarks/ray_evaluator.py --env HalfCheetah-v5 --iterations 2000 --eval-every 250 \
        [--rounds 2] [--json]

Each round runs the same `dsact train` twice, one process at a time, with the compilation cache
warm (an untimed run of the same shapes first): ``--evaluator local`` (evaluation blocks
training; its time is the run's ``eval_s``) and ``--evaluator ray`` (a local Ray started by the
run, one evaluator actor playing the episodes while training goes on). Prints per round both
runs' wall seconds (the whole process: Ray's start included) and their training loop's seconds
(``wall_s`` of the last progress row; for the local run with ``eval_s`` of it evaluating), and
the medians over rounds of: ray / local wall (below 1 the Ray evaluator saves time here, above
1 it costs: on 2 cores its actor and Ray's processes share the cores with the learner), ray /
local loop, ray loop / local loop without its evaluations (1 would be evaluation for free), and
the seconds the Ray run spends outside its loop beyond the local one (Ray's start, the wait for
the last evaluation).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dsact.runs.logger import read_progress


def _train(args, out: Path, name: str, evaluator: str, iterations: int) -> dict:
    cmd = [sys.executable, "-m", "dsact", "train", "--env", args.env, "--protocol", args.protocol,
           "--iterations", str(iterations), "--eval-every", str(args.eval_every),
           "--eval-episodes", str(args.eval_episodes), "--evaluator", evaluator, "--seed", "1",
           "--no-progress", "--no-tensorboard", "--checkpoint-every", "0", "--out", str(out),
           "--run-name", name, *args.train_args.split()]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "MPLBACKEND": "Agg"})
    wall = time.perf_counter() - t0
    progress = read_progress(out / name / "progress.csv")
    return {f"{evaluator}_wall_s": round(wall, 2),
            f"{evaluator}_loop_s": round(progress["wall_s"][-1], 2),
            f"{evaluator}_eval_s": round(progress["eval_s"][-1], 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--protocol", default="paper")
    p.add_argument("--iterations", type=int, default=2000)
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--train-args", default="", help="more `dsact train` flags for every run")
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    args = p.parse_args()
    evaluations = args.iterations // args.eval_every
    rounds = []
    with tempfile.TemporaryDirectory(prefix="dsact-ray-evaluator-") as tmp:
        out = Path(tmp)
        _train(args, out, "warm", "local", args.eval_every)  # fills the compilation cache
        for r in range(args.rounds):
            x = {**_train(args, out, f"local{r}", "local", args.iterations),
                 **_train(args, out, f"ray{r}", "ray", args.iterations)}
            rounds.append(x)
            if not args.json:
                print(f"round {r + 1}: local {x['local_wall_s']:.1f} s (loop {x['local_loop_s']:.1f},"
                      f" of it evaluating {x['local_eval_s']:.1f}), ray {x['ray_wall_s']:.1f} s"
                      f" (loop {x['ray_loop_s']:.1f})", flush=True)
    med = lambda f: round(statistics.median(f(x) for x in rounds), 3)
    res = {"env": args.env, "protocol": args.protocol, "iterations": args.iterations,
           "evaluations": evaluations, "eval_episodes": args.eval_episodes, "rounds": rounds,
           "ray_over_local": med(lambda x: x["ray_wall_s"] / x["local_wall_s"]),
           "loop_ray_over_local": med(lambda x: x["ray_loop_s"] / x["local_loop_s"]),
           "loop_ray_over_local_training": med(
               lambda x: x["ray_loop_s"] / (x["local_loop_s"] - x["local_eval_s"])),
           "outside_loop_extra_s": med(lambda x: (x["ray_wall_s"] - x["ray_loop_s"])
                                       - (x["local_wall_s"] - x["local_loop_s"]))}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{args.env}, {args.protocol}, {args.iterations} iterations, {evaluations}"
              f" evaluations of {args.eval_episodes} episodes (medians over rounds): ray / local"
              f" wall {res['ray_over_local']}; training loop {res['loop_ray_over_local']} (against"
              f" the local loop without its evaluations: {res['loop_ray_over_local_training']});"
              f" Ray's start and the last evaluation's wait add {res['outside_loop_extra_s']} s")


if __name__ == "__main__":
    main()
