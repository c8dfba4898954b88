"""The robot's robustness table: success, collision, smoothness and rejoin of each controller
on the same seeded scenarios, nominal and under each simulated sim-to-real gap.

    python benchmarks/robot_robustness.py classical shipped=policies/MobileRobot-v0_dsac-t.msgpack \
        caps=runs/robot-caps/policy_best.msgpack [--scenarios 100] [--json FILE] [--perturbations ...]

A controller is ``classical`` (pure pursuit with reactive avoidance) or ``NAME=POLICY`` (a run
directory, policy_*.msgpack or exported .npz, as ``dsact robot eval`` takes). A perturbation
is ``nominal`` or ``NAME=VALUE`` of ``dsact.envs.robot.Perturbation``; the default set is one
of each at the edge of (or past) what ``dsact/MobileRobotRandomized-v0`` trains on. Each cell
is ``dsact robot eval`` on scenarios 10000, 10001, ... of the straight path. Prints a
markdown table per controller (success, collision, corridor left, rejoined, the two action
rates, the share at a bound).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dsact.bench import machine
from dsact.envs.robot import perturbation
from dsact.experiments.robot import PurePursuit, check_robot_policy, evaluate, policy_controller

DEFAULT_PERTURBATIONS = ["nominal", "action_delay=2", "obs_noise=0.02", "accel_scale=0.7",
                         "speed_gain=0.8", "obstacle_speed_change=0.5", "action_delay=3"]


def controller(spec: str):
    if spec == "classical":
        return "classical", PurePursuit
    name, sep, path = spec.partition("=")
    if not sep:
        raise SystemExit(f"{spec}: give classical or NAME=POLICY")
    from dsact.policy.export import load_any
    act = load_any(Path(path))
    check_robot_policy(act, path)
    return name, lambda: policy_controller(act)


def perturb(spec: str) -> dict:
    if spec == "nominal":
        return {}
    name, _, value = spec.partition("=")
    out = {name: int(value) if name == "action_delay" else float(value)}
    perturbation(out)  # checked
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("controllers", nargs="+")
    p.add_argument("--perturbations", nargs="+", default=DEFAULT_PERTURBATIONS)
    p.add_argument("--scenarios", type=int, default=100)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    controllers = [controller(c) for c in args.controllers]
    rows = []
    for spec in args.perturbations:
        for name, make in controllers:
            t = time.perf_counter()
            res = evaluate(make(), args.scenarios, perturb=perturb(spec))
            rows.append({"controller": name, "perturbation": spec, **res,
                         "seconds": round(time.perf_counter() - t, 1)})
            print(json.dumps(rows[-1]), flush=True)
    print(f"\nmachine: {machine()}; {args.scenarios} scenarios (seeds 10000-"
          f"{10_000 + args.scenarios - 1}), straight path")
    print("| controller | perturbation | success | collision | corridor left | rejoined (0.1 m)"
          " | accel rate (m/s^3) | angular accel rate (rad/s^3) | at a bound |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in sorted(rows, key=lambda r: [c[0] for c in controllers].index(r["controller"])):
        print(f"| {r['controller']} | {r['perturbation']} | {r['success_rate']:.2f} |"
              f" {r['collision_rate']:.2f} | {r['left_corridor_rate']:.2f} |"
              f" {r['rejoined_rate']:.2f} | {r['accel_rate_m_s3']:.2f} |"
              f" {r['angular_accel_rate_rad_s3']:.2f} | {r['at_bound_share']:.2f} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine(), "scenarios": args.scenarios,
                                         "controllers": args.controllers, "rows": rows},
                                        indent=1) + "\n")


if __name__ == "__main__":
    main()
