"""Per-action latency of the deployment runtimes at the paper's network size (3 x 256 GELU),
for a small and a large task shape, and of the shipped robot policies, with a real-time drive:

    python benchmarks/deploy_latency.py [--calls N] [--json] [--out FILE]

The shape policies are freshly initialised (latency does not depend on the weights' values);
each policy is measured by `dsact deploy bench`'s function on one core: the numpy runtime and
onnxruntime (one thread), median / p99 / max over N single-observation calls. Then `dsact
deploy run`'s 50 Hz drive of scenario 10000 with the first robot policy. ``--out`` writes every
result, with the machine and the hypervisor's share of the CPU, as one JSON file (the robot
page's latency figures come from docs/robot/deploy_latency.json).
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
from dsact.bench import cpu_ticks, machine, steal_fraction  # noqa: E402
from dsact.experiments.realtime import run_realtime  # noqa: E402
from dsact.policy.deploy import bench_deploy, format_result  # noqa: E402
from dsact.runs.outputs import check_output_file, to_json, write_output  # noqa: E402
from dsact.envs import EnvSpec  # noqa: E402
from dsact.policy.jax_policy import Policy  # noqa: E402

SHAPES = {"Pendulum-v1": (3, 1), "Humanoid-v4": (376, 17)}
ROBOT_POLICIES = ["policies/MobileRobot-v2_dsac-t.msgpack", "policies/MobileRobot-v0_dsac-t.msgpack"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=10_000, help="timed calls per runtime")
    p.add_argument("--algo", default="dsac-t", help="whose actor the shape policies are")
    p.add_argument("--policies", nargs="*", default=ROBOT_POLICIES,
                   help="policy files timed after the shapes (the first also drives)")
    p.add_argument("--json", action="store_true", help="print each result as one JSON line")
    p.add_argument("--out", type=Path, default=None, help="also write every result here")
    args = p.parse_args()
    if args.out is not None:
        check_output_file(args.out, "--out", (".json",), overwrite=True)
    results = []
    ticks = cpu_ticks()
    with tempfile.TemporaryDirectory() as d:
        sources = []
        for env_id, (obs, act) in SHAPES.items():
            cfg = build_config(env_id=env_id, algo=args.algo)
            spec = EnvSpec(env_id, (obs,), "float32", (-1.0,) * act, (1.0,) * act)
            learner = registry.make_algorithm(args.algo, cfg.algo, obs, -np.ones(act), np.ones(act))
            policy = Policy(learner, learner.init(jax.random.PRNGKey(0)).actor, spec,
                            {"config": cfg.to_dict(), "env": spec.to_dict()})
            sources.append(policy.save(Path(d) / f"{env_id}.msgpack"))
        for path in [*sources, *map(Path, args.policies)]:
            res = bench_deploy(path, args.calls)
            if path in sources:
                res["policy"] = f"a fresh {args.algo} actor ({res['env_id']}'s shape)"
            results.append(res)
            print(json.dumps(res) if args.json else format_result(res), flush=True)
    drive = None
    if args.policies:
        drive = run_realtime(args.policies[0], None, None, 10_000, "straight", "final")
        drive["policy"] = args.policies[0]
        print(json.dumps(drive) if args.json else f"drive: {drive}", flush=True)
    stolen = steal_fraction(ticks, cpu_ticks())
    print(f"steal_fraction {stolen}", flush=True)
    if args.out is not None:
        write_output(args.out, to_json({"machine": machine(), "steal_fraction": stolen,
                                        "calls": args.calls, "bench": results,
                                        "drive": drive}, indent=1) + "\n")


if __name__ == "__main__":
    main()
