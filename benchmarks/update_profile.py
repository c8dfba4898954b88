"""Where the learner's time goes: an XLA:CPU profile of the update by op kind, and the matmul
ceilings that bound the roofline fraction.

    python benchmarks/update_profile.py [--algo dsac-t] [--obs-dim 376] [--act-dim 17]

Part 1 traces 40 updates as the trainer runs them (state donated, phase from the host) with
jax.profiler and prints, per op kind (fusion names without their numbers), the thread time per
iteration and the count per iteration; thread times of both worker threads add up, so their sum
can exceed the wall time per iteration (printed first). Part 2 times, in the same process,
a chain of dependent 256 x 256 matmuls, two independent chains, and the weight-gradient product
x^T dy with and without x pre-transposed, each as a fraction of the 2048^3 matmul peak.
"""

import argparse
import collections
import glob
import re
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from dsact import registry
from dsact.algos import Batch
from dsact.bench import matmul_peak_gflops
from dsact.config import build_config


def profile(algo: str, obs_dim: int, act_dim: int, n: int = 40) -> None:
    from jax._src.lib import _profile_data
    rng, b = np.random.default_rng(0), 256
    batch = Batch(*(jnp.asarray(x, jnp.float32) for x in (
        rng.normal(size=(b, obs_dim)), rng.uniform(-1, 1, (b, act_dim)), rng.normal(size=b),
        rng.normal(size=(b, obs_dim)), np.zeros(b))))
    learner = registry.make_algorithm(algo, build_config(algo=algo).algo, obs_dim, -np.ones(act_dim),
                         np.ones(act_dim))
    state, done = learner.init(jax.random.PRNGKey(0)), 0
    for _ in range(10):
        state, _ = learner.step(state, batch, donate=True, phase=done)
        done += 1
    jax.block_until_ready(state)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(n):
                state, _ = learner.step(state, batch, donate=True, phase=done)
                done += 1
            jax.block_until_ready(state)
        data = _profile_data.ProfileData.from_file(glob.glob(f"{d}/**/*.xplane.pb", recursive=True)[0])
    total, count, wall = collections.Counter(), collections.Counter(), 0.0
    for plane in data.planes:
        for line in plane.lines:
            if "Eigen" not in line.name and "PjRt" not in line.name:
                continue
            for ev in line.events:
                if "wait for completion" in ev.name:
                    wall += ev.duration_ns
                if ev.name.startswith(("ThunkExecutor", "end:")):
                    continue
                kind = re.sub(r"[.\d]+$", "", ev.name)
                total[kind] += ev.duration_ns
                count[kind] += 1
    print(f"{algo} {obs_dim}x{act_dim}: wall {wall / 1e6 / n:.2f} ms per iteration (profiled)")
    for kind, ns in total.most_common(14):
        print(f"  {ns / 1e6 / n:7.3f} thread-ms/iteration  {count[kind] / n:6.1f}/iteration  {kind}")


def _best(f, *args, seconds=1.5):
    jax.block_until_ready(f(*args))
    best, end = 1e9, time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return best


def ceilings() -> None:
    peak = matmul_peak_gflops(seconds=1.5)
    key = jax.random.PRNGKey(0)
    x = jax.random.normal(key, (256, 256))
    w = jax.random.normal(key, (256, 256)) / 16
    flop = 2 * 256**3

    def chain(x, w, n=16):
        for _ in range(n):
            x = x @ w
        return x

    one = flop * 16 / _best(jax.jit(chain), x, w) / 1e9
    two = 2 * flop * 16 / _best(jax.jit(lambda x, w: (chain(x, w), chain(x + 1, w * 0.9))), x, w) / 1e9
    xt = jnp.asarray(np.asarray(x).T)
    grad_t = flop / _best(jax.jit(lambda x, dy: x.T @ dy), x, w) / 1e9
    grad_pre = flop / _best(jax.jit(lambda xt, dy: xt @ dy), xt, w) / 1e9
    print(f"matmul peak (2048^3) {peak:.1f} GFLOP/s")
    print(f"  one chain of 16 dependent 256^3 matmuls: {one:.1f} GFLOP/s = {one / peak:.2f} of peak")
    print(f"  two independent chains:                  {two:.1f} GFLOP/s = {two / peak:.2f} of peak")
    print(f"  weight gradient x^T dy (256^3):          {grad_t:.1f} GFLOP/s = {grad_t / peak:.2f} of peak")
    print(f"  the same with x pre-transposed:          {grad_pre:.1f} GFLOP/s = {grad_pre / peak:.2f} of peak")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", default="dsac-t")
    ap.add_argument("--obs-dim", type=int, default=376)
    ap.add_argument("--act-dim", type=int, default=17)
    args = ap.parse_args()
    profile(args.algo, args.obs_dim, args.act_dim)
    ceilings()


if __name__ == "__main__":
    main()
