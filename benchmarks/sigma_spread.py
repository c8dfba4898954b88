"""How small do DSAC's sigmas get, and how much of the critic's gradient rides on them?

    python benchmarks/sigma_spread.py RUN_DIR [--json]

Loads the newest checkpoint of a DSAC-family run (it must include the replay buffer), runs
each online critic over every buffered transition, and prints per critic: quantiles of sigma,
the fraction of transitions with sigma below 1e-3 / 0.1 / 1 (and how many of those are
terminal transitions, whose return distribution truly is a point), the share of the
mean-related gradient weight 1 / (sigma^2 + epsilon) that they carry, and their share of the
actual coefficient |y_q - Q| / (sigma^2 + epsilon) of grad Q (the paper's critic gradient, up
to the common weight omega): the figures that say whether a few near-zero sigmas dominate the
critic's update.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dsact import networks as nets
from dsact.algos import Batch
from dsact.runs.checkpoint import list_checkpoints, load_checkpoint
from dsact.config import config_from_dict
from dsact.training.lifecycle import start_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ckpt = list_checkpoints(args.run_dir)[-1]
    # read the run without claiming its directory: a trainer of its config in a scratch one
    cfg = config_from_dict(json.loads((args.run_dir / "config.json").read_text()))
    trainer = start_run(cfg, Path(tempfile.mkdtemp()) / "probe")
    load_checkpoint(trainer, ckpt)
    data = trainer.buffer.state_dict()
    obs = data["data/obs"]
    eps = cfg.algo.epsilon
    state, algo = trainer.state, trainer.algo
    sig, td = [], []
    for start in range(0, len(obs), 4096):
        part = Batch(*(jnp.asarray(data[f"data/{k}"][start:start + 4096]) for k in
                       ("obs", "action", "reward", "next_obs", "terminated")))
        q, s = nets.critics_apply(state.critic, part.obs, part.action, cfg.algo.activation)
        y_q, _ = algo.targets(state, part, jax.random.PRNGKey(start))
        sig.append(np.asarray(s))
        td.append(np.abs(np.asarray(y_q)[None] - np.asarray(q)))
    sigma = np.concatenate(sig, axis=1)  # (n_critics, N)
    abs_td = np.concatenate(td, axis=1)
    terminated = data["data/terminated"] > 0.5
    trainer.close()
    out = {"run_dir": str(args.run_dir), "checkpoint": ckpt.name, "transitions": int(len(obs)),
           "epsilon": eps, "critics": []}
    out["frac_terminated"] = float(terminated.mean())
    for i, s in enumerate(sigma):
        w = 1.0 / (s.astype(np.float64) ** 2 + eps)
        g = w * abs_td[i]  # |coefficient of grad Q| per transition, before the weight omega
        row = {"critic": i + 1,
               "quantiles": {q: float(np.quantile(s, q)) for q in (0.0, 0.001, 0.01, 0.1, 0.5, 0.9)},
               "mean": float(s.mean())}
        for thr in (1e-3, 0.1, 1.0):
            below = s < thr
            row[f"frac_below_{thr:g}"] = float(below.mean())
            row[f"weight_share_below_{thr:g}"] = float(w[below].sum() / w.sum())
            row[f"grad_share_below_{thr:g}"] = float(g[below].sum() / g.sum())
            row[f"terminated_among_below_{thr:g}"] = float(terminated[below].mean()) if below.any() else 0.0
        out["critics"].append(row)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.run_dir} ({ckpt.name}, {len(obs)} transitions, epsilon {eps})")
    for row in out["critics"]:
        q = row["quantiles"]
        print(f"critic {row['critic']}: sigma mean {row['mean']:.3g}; min {q[0.0]:.3g}, 0.1% {q[0.001]:.3g},"
              f" 1% {q[0.01]:.3g}, 10% {q[0.1]:.3g}, median {q[0.5]:.3g}, 90% {q[0.9]:.3g}")
        for thr in (1e-3, 0.1, 1.0):
            print(f"  sigma < {thr:g}: {100 * row[f'frac_below_{thr:g}']:.2f}% of transitions"
                  f" ({100 * row[f'terminated_among_below_{thr:g}']:.0f}% of them terminal),"
                  f" {100 * row[f'weight_share_below_{thr:g}']:.1f}% of the grad-Q weight,"
                  f" {100 * row[f'grad_share_below_{thr:g}']:.1f}% of |grad-Q coefficient|")
    print(f"terminal transitions: {100 * out['frac_terminated']:.2f}% of the buffer")


if __name__ == "__main__":
    main()
