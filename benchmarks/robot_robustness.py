"""The robot's tables: success, collisions, tracking, rejoin and smoothness of each controller
on the same seeded scenarios, on each path family, nominal and under each simulated
sim-to-real gap; and, for each policy, the rows where it falls behind the classical one.

    python benchmarks/robot_robustness.py classical shipped=policies/MobileRobot-v0_dsac-t.msgpack \
        [--paths straight curved random heldout] [--perturbations nominal action_delay=2 ...] \
        [--scenarios 100] [--json FILE]

A controller is ``classical`` (pure pursuit with reactive avoidance) or ``NAME=POLICY`` (a run
directory, policy_*.msgpack, checkpoint or exported .npz, as ``dsact robot eval`` takes; it
sees the observation of the env version it was trained on). A path is one ``dsact robot eval
--path`` takes: ``straight``, ``curved``, or a family drawn per scenario (``random``, the v4
training family; ``heldout``, one no policy trains on). A perturbation is ``nominal`` or
``NAME=VALUE`` of ``dsact.envs.robot.Perturbation``; the default set is one of each at the
edge of (or past) what ``dsact/MobileRobotRandomized-v0`` trains on. Each cell is ``dsact
robot eval`` on scenarios 10000, 10001, ... (the test set). Prints a tracking table (nominal)
and a robustness table, then the verdict: a policy is at or above the classical controller
where its success, rejoin are no lower, its collisions, corridor exits, lateral errors and
time no higher, its action rates at most a quarter of the classical ones.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from dsact.bench import machine
from dsact.envs.robot import perturbation
from dsact.errors import ConfigError
from dsact.experiments.robot import controller_from_spec, evaluate

DEFAULT_PERTURBATIONS = ["nominal", "action_delay=2", "obs_noise=0.02", "accel_scale=0.7",
                         "speed_gain=0.8", "obstacle_speed_change=0.5", "action_delay=3"]

#: (result key, column, better): the rows a policy must hold against the classical controller
#: (``higher``/``lower``: at or above / at or below; ``quarter``: at most a quarter).
ROWS = [("success_rate", "success", "higher"), ("collision_rate", "collision", "lower"),
        ("left_corridor_rate", "corridor left", "lower"),
        ("mean_lateral_error_m", "mean lat (m)", "lower"),
        ("max_lateral_error_m", "max lat (m)", "lower"),
        ("rejoined_rate", "rejoined (0.1 m)", "higher"),
        ("mean_time_to_complete_s", "time (s)", "lower"),
        ("accel_rate_m_s3", "accel rate (m/s^3)", "quarter"),
        ("angular_accel_rate_rad_s3", "angular accel rate (rad/s^3)", "quarter")]


def perturb(spec: str) -> dict:
    if spec == "nominal":
        return {}
    name, _, value = spec.partition("=")
    out = {name: int(value) if name == "action_delay" else float(value)}
    perturbation(out)  # checked
    return out


def behind(row: dict, anchor: dict) -> list[str]:
    """The columns where ``row`` falls behind ``anchor`` (the classical controller's row of
    the same path and perturbation)."""
    out = []
    for key, column, better in ROWS:
        mine, theirs = row[key], anchor[key]
        if math.isnan(mine) or math.isnan(theirs):
            continue
        worse = {"higher": mine < theirs, "lower": mine > theirs,
                 "quarter": mine > theirs / 4}[better]
        if worse:
            out.append(f"{column} {mine:.3g} vs {theirs:.3g}")
    return out


def table(rows: list[dict], keys: list[tuple[str, str]]) -> list[str]:
    head = "| controller | path | perturbation | " + " | ".join(c for _, c in keys) + " |"
    lines = [head, "|---|---|---|" + "---:|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['controller']} | {r['path']} | {r['perturbation']} | "
                     + " | ".join(f"{r[k]:.2f}" if k != "max_lateral_error_m" else f"{r[k]:.3f}"
                                  for k, _ in keys) + " |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("controllers", nargs="+",
                   help="classical, or NAME=POLICY (a run directory, policy file, checkpoint"
                        " or exported .npz)")
    p.add_argument("--paths", nargs="+", default=["straight"],
                   help="straight, curved, a path family or a JSON file of (x, y) points")
    p.add_argument("--perturbations", nargs="+", default=DEFAULT_PERTURBATIONS,
                   help="nominal or NAME=VALUE, one row of the table each")
    p.add_argument("--scenarios", type=int, default=100, help="scenarios per row (seeds)")
    p.add_argument("--json", type=Path, help="also write every row here")
    args = p.parse_args()
    try:
        controllers = [controller_from_spec(c) for c in args.controllers]
    except (ConfigError, FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}")
    rows = []
    for path in args.paths:
        for spec in args.perturbations:
            for name, make, seen in controllers:
                t = time.perf_counter()
                res = evaluate(make(), args.scenarios, perturb=perturb(spec), path=path, **seen)
                rows.append({"controller": name, "path": path, "perturbation": spec, **res,
                             "seconds": round(time.perf_counter() - t, 1)})
                print(json.dumps(rows[-1]), flush=True)
    order = [c[0] for c in controllers]
    rows.sort(key=lambda r: (args.paths.index(r["path"]), order.index(r["controller"])))
    print(f"\nmachine: {machine()}; {args.scenarios} scenarios (seeds 10000-"
          f"{10_000 + args.scenarios - 1})")
    print("\n".join(table([r for r in rows if r["perturbation"] == "nominal"],
                          [(k, c) for k, c, _ in ROWS])))
    print()
    print("\n".join(table(rows, [("success_rate", "success"), ("collision_rate", "collision"),
                                 ("left_corridor_rate", "corridor left"),
                                 ("rejoined_rate", "rejoined (0.1 m)"),
                                 ("accel_rate_m_s3", "accel rate (m/s^3)"),
                                 ("angular_accel_rate_rad_s3", "angular accel rate (rad/s^3)"),
                                 ("at_bound_share", "at a bound")])))
    anchors = {(r["path"], r["perturbation"]): r for r in rows if r["controller"] == "classical"}
    verdicts = {}
    for name in order:
        if name == "classical" or not anchors:
            continue
        lost = {f"{r['path']}, {r['perturbation']}": behind(r, anchors[r["path"], r["perturbation"]])
                for r in rows if r["controller"] == name}
        lost = {k: v for k, v in lost.items() if v}
        verdicts[name] = lost
        print(f"\n{name}: " + ("at or above the classical controller on every row" if not lost
                               else f"behind on {len(lost)} of {len(rows) // len(order)} rows:"))
        for where, cols in lost.items():
            print(f"  {where}: {'; '.join(cols)}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine(), "scenarios": args.scenarios,
                                         "controllers": args.controllers, "paths": args.paths,
                                         "rows": rows, "behind": verdicts}, indent=1) + "\n")


if __name__ == "__main__":
    main()
