"""What each learner optimisation is worth, measured side by side in one process.

    python benchmarks/learner_ab.py [--obs-dim 376] [--act-dim 17] [--rounds 8] \
        [--policy-delay 2] [--variants NAME ...]

Variants, each timed for 1 s per round in interleaved rounds (the machine is noisy, so only
ratios within a round are compared): ``plain`` (state not donated, actor step behind
``lax.cond``: the naive path), ``donate`` (state donated), ``donate+phase`` (donated, actor
step compiled in or out from the host's count: what the trainer does), ``gelu-erfc`` (the same
with the exact GELU as ``jax.nn.gelu(approximate=False)`` computes it -- erfc form, derivative
by autodiff -- the activation of earlier versions; ``networks.gelu`` gives its derivative in
closed form), ``flat-adam`` (the same with Adam on one flat parameter vector per optimiser,
``optax.flatten``) and ``relu`` (the same with ReLU instead of exact GELU, for scale). Prints
per variant the median it/s and the median ratios to ``plain`` and to ``donate+phase`` (those
of them that ran: ``--variants`` picks some, e.g. ``--variants donate+phase gelu-erfc``).
"""

import argparse
import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dsact import networks, registry
from dsact.algos import Batch
from dsact.algos.base import adam
from dsact.config import build_config


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--obs-dim", type=int, default=376)
    ap.add_argument("--act-dim", type=int, default=17)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--policy-delay", type=int, default=None,
                    help="the actor's update period (default: the paper's 2; the"
                         " sample-efficient preset's is 1)")
    ap.add_argument("--variants", nargs="+", default=None, metavar="NAME",
                    help="run only these variants (default: all)")
    args = ap.parse_args()
    od, ad, b = args.obs_dim, args.act_dim, 256
    rng = np.random.default_rng(0)
    batch = Batch(*(jnp.asarray(x, jnp.float32) for x in (
        rng.normal(size=(b, od)), rng.uniform(-1, 1, (b, ad)), rng.normal(size=b),
        rng.normal(size=(b, od)), np.zeros(b))))

    def learner(**kw):
        if args.policy_delay is not None:
            kw["policy_delay"] = args.policy_delay
        return registry.make_algorithm("dsac-t", build_config(algo="dsac-t", **kw).algo, od,
                                       -np.ones(ad), np.ones(ad))

    gelu, relu, erfc, flat = learner(), learner(activation="relu"), learner(), learner()
    flat.actor_tx, flat.critic_tx = (optax.flatten(adam(flat.cfg.actor_lr)),
                                     optax.flatten(adam(flat.cfg.critic_lr)))
    networks._ACTIVATIONS["gelu-erfc"] = lambda x: jax.nn.gelu(x, approximate=False)
    erfc.cfg = dataclasses.replace(erfc.cfg, activation="gelu-erfc")  # looked up when traced
    variants = {"plain": (gelu, False, False), "donate": (gelu, True, False),
                "donate+phase": (gelu, True, True), "gelu-erfc": (erfc, True, True),
                "flat-adam": (flat, True, True), "relu": (relu, True, True)}
    if args.variants:
        unknown = sorted(set(args.variants) - set(variants))
        if unknown:
            ap.error(f"unknown variants {unknown}; choose from {list(variants)}")
        variants = {k: v for k, v in variants.items() if k in args.variants}
    states = {k: v[0].init(jax.random.PRNGKey(0)) for k, v in variants.items()}
    counts = {k: 0 for k in variants}
    rates = {k: [] for k in variants}

    def run(name, seconds):
        algo, donate, phased = variants[name]
        state, n, t0 = states[name], 0, time.perf_counter()
        while True:
            for _ in range(8):
                state, _ = algo.step(state, batch, donate=donate,
                                     phase=counts[name] if phased else None)
                counts[name] += 1
                n += 1
            jax.block_until_ready(state)
            if time.perf_counter() - t0 >= seconds:
                break
        states[name] = state
        return n / (time.perf_counter() - t0)

    for name in variants:
        run(name, 0.3)  # compile and warm up
    for _ in range(args.rounds):
        for name in variants:
            rates[name].append(run(name, 1.0))
    for name, r in rates.items():
        ratios = ", ".join(
            f"to {ref} {statistics.median(a / p for a, p in zip(r, rates[ref])):.3f}"
            for ref in ("plain", "donate+phase") if ref in rates)
        print(f"{name:16s} {statistics.median(r):7.1f} it/s (median of {args.rounds})"
              + (f"  ratio {ratios}" if ratios else ""))


if __name__ == "__main__":
    main()
