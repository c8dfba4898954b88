"""Where a training iteration's wall time goes on the host: cProfile over the trainer loop.

    python benchmarks/trainer_profile.py [--env Humanoid-v4] [--iterations 400]

Runs the default DSAC-T trainer (paper protocol, a 2,000-sample warm-up to save time) for 50
iterations to compile and warm up, then profiles ``iterations`` more and prints the wall time
per iteration and the 14 functions with the most time of their own; ``collect`` (the sampler:
env steps and host acting) is listed with its cumulative time.
"""

import argparse
import cProfile
import pstats
import tempfile
import time

from dsact.config import build_config
from dsact.training.lifecycle import start_run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="Humanoid-v4")
    ap.add_argument("--iterations", type=int, default=400)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        cfg = build_config(env_id=args.env, warmup=2000, eval_every=10**6, iterations=10**6,
                           progress=False, checkpoint_every=0)
        trainer = start_run(cfg, f"{d}/run")
        trainer.run(50)
        prof, t0 = cProfile.Profile(), time.perf_counter()
        prof.enable()
        trainer.run(50 + args.iterations)
        prof.disable()
        ms = (time.perf_counter() - t0) / args.iterations * 1e3
        print(f"{args.env}: {ms:.2f} ms per iteration (under cProfile)")
        stats = pstats.Stats(prof)
        stats.sort_stats("tottime").print_stats(14)
        stats.print_stats("collect")


if __name__ == "__main__":
    main()
