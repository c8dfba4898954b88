"""Per-action latency of the deployment runtimes at the paper's network size (3 x 256 GELU),
for a small and a large task shape: `python benchmarks/deploy_latency.py [--calls N] [--json]`.

The policies are freshly initialised (latency does not depend on the weights' values); each is
saved as a policy file and measured by `dsact deploy bench`'s function on one core: the numpy
runtime and onnxruntime (one thread), median / p99 / max over N single-observation calls.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

from dsact import registry  # noqa: E402
from dsact.config import build_config  # noqa: E402
from dsact.policy.deploy import bench_deploy, format_result  # noqa: E402
from dsact.envs import EnvSpec  # noqa: E402
from dsact.policy.jax_policy import Policy  # noqa: E402

SHAPES = {"Pendulum-v1": (3, 1), "Humanoid-v4": (376, 17)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--calls", type=int, default=10_000)
    p.add_argument("--algo", default="dsac-t")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for env_id, (obs, act) in SHAPES.items():
            cfg = build_config(env_id=env_id, algo=args.algo)
            spec = EnvSpec(env_id, (obs,), "float32", (-1.0,) * act, (1.0,) * act)
            learner = registry.make_algorithm(args.algo, cfg.algo, obs, -np.ones(act), np.ones(act))
            policy = Policy(learner, learner.init(jax.random.PRNGKey(0)).actor, spec,
                            {"config": cfg.to_dict(), "env": spec.to_dict()})
            path = policy.save(Path(d) / f"{env_id}.msgpack")
            res = bench_deploy(path, args.calls)
            print(json.dumps(res) if args.json else format_result(res), flush=True)


if __name__ == "__main__":
    main()
