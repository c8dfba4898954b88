"""Which conv formulation XLA:CPU runs fastest for the paper's encoder, measured in one run.

    python benchmarks/conv_layout.py [--batch 256] [--seconds 3] [--json]

The encoder (six 'valid' convs, kernels 4,3,3,3,3,3, strides 2,2,2,2,1,1, channels
8-16-32-64-128-256, ReLU) on a batch of uint8 96x96x3 images, forward alone and forward +
backward (the gradient of a scalar of the embedding w.r.t. the weights, as the critic loss
needs), in four formulations:

* ``nhwc``:   ``lax.conv_general_dilated`` on NHWC (the env's layout; no transposes);
* ``nchw``:   the same on NCHW (one transpose of the input);
* ``im2col``: every layer as patch extraction (k*k strided slices, concatenated) and one matmul;
* ``hybrid``: ``lax.conv`` forward, im2col-matmul backward (a custom VJP).

Prints milliseconds per call (median of rounds, interleaved) and each one's ratio to nhwc.
With ``--update``, also the whole DSAC-T update at the CarRacing shape (2 actions) as dsact
runs it (im2col where an encoder is trained, lax.conv elsewhere) against lax.conv everywhere,
in interleaved rounds: iterations/s of each and the ratio.
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from dsact import networks as nets
from dsact.bench import machine

CHANNELS = (8, 16, 32, 64, 128, 256)


_patches = nets._patches  # (n, oh, ow, k*k*c), in the HWIO order of the weights


def _conv(x, w, s, layout):
    if layout == "nchw":
        return jax.lax.conv_general_dilated(x, w, (s, s), "VALID",
                                            dimension_numbers=("NCHW", "HWIO", "NCHW"))
    return jax.lax.conv_general_dilated(x, w, (s, s), "VALID",
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _hybrid_conv(x, w, s):
    return _conv(x, w, s, "nhwc")


def _hybrid_fwd(x, w, s):
    return _conv(x, w, s, "nhwc"), (x, w)


def _hybrid_bwd(s, res, dy):
    x, w = res
    k, out = w.shape[0], w.shape[-1]
    p, p_vjp = jax.vjp(lambda x: _patches(x, k, s), x)
    dw = jnp.einsum("nhwp,nhwo->po", p, dy).reshape(w.shape)
    dx = p_vjp(dy @ w.reshape(-1, out).T)[0]
    return dx, dw


_hybrid_conv.defvjp(_hybrid_fwd, _hybrid_bwd)


def encoder(layers, obs, kind: str):
    x = obs.astype(jnp.float32) * nets.PIXEL_SCALE
    if kind == "nchw":
        x = jnp.transpose(x, (0, 3, 1, 2))
    for layer, s in zip(layers, nets.CONV_STRIDES):
        w, b = layer["w"], layer["b"]
        if kind == "im2col":
            x = _patches(x, w.shape[0], s) @ w.reshape(-1, w.shape[-1])
        elif kind == "hybrid":
            x = _hybrid_conv(x, w, s)
        else:
            x = _conv(x, w, s, kind)
        x = jax.nn.relu(x + (b[None, :, None, None] if kind == "nchw" else b))
    return x.reshape(x.shape[0], -1)


def _ms(fn, args, seconds):
    jax.block_until_ready(fn(*args))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        out = fn(*args)
        n += 1
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / n * 1e3


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--seconds", type=float, default=2.0, help="per formulation and round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--update", action="store_true", help="also time the whole DSAC-T update")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    layers = nets.init_conv(jax.random.PRNGKey(0), 3, CHANNELS)
    obs = jnp.asarray(np.random.default_rng(0).integers(0, 256, (args.batch, 96, 96, 3),
                                                        dtype=np.uint8))
    kinds = ("nhwc", "nchw", "im2col", "hybrid")
    ref = encoder(layers, obs, "nhwc")
    ref_g = jax.grad(lambda l: jnp.sum(encoder(l, obs, "nhwc") ** 2))(layers)
    fns = {}
    for kind in kinds:
        fwd = jax.jit(functools.partial(encoder, kind=kind))
        grad = jax.jit(jax.grad(lambda l, o, kind=kind: jnp.sum(encoder(l, o, kind) ** 2)))
        np.testing.assert_allclose(fwd(layers, obs), ref, rtol=2e-4, atol=2e-4)
        for a, b in zip(jax.tree_util.tree_leaves(grad(layers, obs)), jax.tree_util.tree_leaves(ref_g)):
            np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-3 * float(jnp.max(jnp.abs(b))))
        fns[kind] = (fwd, grad)
    times = {k: {"fwd": [], "fwd_bwd": []} for k in kinds}
    for _ in range(args.rounds):
        for kind, (fwd, grad) in fns.items():
            times[kind]["fwd"].append(_ms(fwd, (layers, obs), args.seconds / 2))
            times[kind]["fwd_bwd"].append(_ms(grad, (layers, obs), args.seconds / 2))
    res = {"batch": args.batch, "machine": machine(),
           "jax": jax.__version__, "ms": {}}
    for kind in kinds:
        res["ms"][kind] = {m: round(float(np.median(v)), 2) for m, v in times[kind].items()}
    base = res["ms"]["nhwc"]
    for kind in kinds:
        res["ms"][kind]["fwd_vs_nhwc"] = round(res["ms"][kind]["fwd"] / base["fwd"], 3)
        res["ms"][kind]["fwd_bwd_vs_nhwc"] = round(res["ms"][kind]["fwd_bwd"] / base["fwd_bwd"], 3)
    if args.update:
        res["update_it_s"] = update_ab(args.batch, args.seconds, args.rounds)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"encoder on {args.batch} x 96x96x3 (ms per call; ratio to nhwc)")
    for kind in kinds:
        m = res["ms"][kind]
        print(f"  {kind:7s} forward {m['fwd']:8.2f} ({m['fwd_vs_nhwc']:.2f})   forward+backward"
              f" {m['fwd_bwd']:8.2f} ({m['fwd_bwd_vs_nhwc']:.2f})")
    if args.update:
        u = res["update_it_s"]
        print(f"DSAC-T update, batch {args.batch}: as dsact runs it {u['dsact']} it/s, lax.conv"
              f" everywhere {u['lax_conv_everywhere']} it/s, ratio {u['ratio']}")
    return 0


def update_ab(batch: int, seconds: float, rounds: int) -> dict:
    from dsact import registry
    from dsact.algos.base import Batch
    from dsact.config import build_config

    real = nets.conv_encoder
    forced = lambda layers, obs, strides=nets.CONV_STRIDES, trained=False: real(  # noqa: E731
        layers, obs, strides, trained=False)
    rng = np.random.default_rng(0)
    px = lambda: jnp.asarray(rng.integers(0, 256, (batch, 96, 96, 3), dtype=np.uint8))  # noqa: E731
    b = Batch(px(), jnp.asarray(rng.uniform(-1, 1, (batch, 2)), jnp.float32),
              jnp.asarray(rng.normal(size=batch), jnp.float32), px(), jnp.zeros(batch, jnp.float32))
    runs = {}
    for name, fn in (("dsact", real), ("lax_conv_everywhere", forced)):
        nets.conv_encoder = fn
        algo = registry.make_algorithm("dsac-t", build_config().algo, (96, 96, 3),
                                       -np.ones(2), np.ones(2))
        state = algo.init(jax.random.PRNGKey(0))
        for phase in (0, 1):  # compile both programs while the encoder is patched
            state, _ = algo.step(state, b, donate=True, phase=phase)
        runs[name] = [algo, state, 0, []]
    nets.conv_encoder = real
    for _ in range(rounds):
        for name, r in runs.items():
            algo, state, n = r[0], r[1], r[2]
            jax.block_until_ready(state)
            t0, done = time.perf_counter(), 0
            while time.perf_counter() - t0 < seconds:
                state, _ = algo.step(state, b, donate=True, phase=n + done)
                done += 1
            jax.block_until_ready(state)
            r[1], r[2] = state, n + done
            r[3].append(done / (time.perf_counter() - t0))
    out = {k: round(float(np.median(r[3])), 3) for k, r in runs.items()}
    out["ratio"] = round(out["dsact"] / out["lax_conv_everywhere"], 3)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
