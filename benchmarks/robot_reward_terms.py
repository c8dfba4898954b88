"""What each term of a robot reward charges one drive: the return of a controller's drive of one
seeded scenario, split into its terms, for the classical controller and any policies side by
side. It says which behaviour a reward prices above which (e.g. yielding to an obstacle against
swerving around it), the question a table of outcomes cannot answer.

    python benchmarks/robot_reward_terms.py classical "v7 s1 90k=RUN/checkpoints/ckpt_000090000.msgpack" \
        --env dsact/MobileRobot-v7 --path straight --seed 10000

A controller is ``classical`` or ``NAME=POLICY``, as ``benchmarks/robot_robustness.py`` takes.
The drive is ``dsact robot eval``'s (the policy sees its own env version's observation); its
actions are then replayed, one term's weight at a time, in the env of ``--env``'s reward, so
each term's share is exact: the reward is a sum of weighted terms, the replay checks that the
shares add up to the full return.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import gymnasium as gym

from dsact.envs.robot import MobileRobotEnv, register
from dsact.errors import ConfigError
from dsact.experiments.robot import controller_from_spec, run_scenario

#: The weighted terms of :class:`dsact.envs.robot.RewardWeights` (the other fields shape them).
TERMS = ("lateral", "heading", "speed", "acc", "alpha", "proximity", "lateral_l1", "end_lateral",
         "lateral_clear", "action_rate", "action_rate_l1", "lateral_excess", "collision_penalty",
         "corridor_penalty")


def replay_return(actions, weights, seed: int, env_kwargs: dict) -> float:
    env = MobileRobotEnv(weights=weights, **env_kwargs)
    env.reset(seed=seed)
    total = 0.0
    for a in actions:
        _, r, terminated, truncated, _ = env.step(a)
        total += r
        if terminated or truncated:
            break
    return total


def terms_of(actions, weights, seed: int, env_kwargs: dict) -> dict:
    """Each weighted term's return over the replayed drive, and ``total`` (all weights)."""
    alone = replace(weights, **{t: 0.0 for t in TERMS})
    out = {t: replay_return(actions, replace(alone, **{t: getattr(weights, t)}), seed, env_kwargs)
           for t in TERMS if getattr(weights, t)}
    out["total"] = replay_return(actions, weights, seed, env_kwargs)
    if abs(sum(v for k, v in out.items() if k != "total") - out["total"]) > 1e-6 * (1 + abs(out["total"])):
        raise AssertionError("the terms do not add up to the return; a term is missing from TERMS")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("controllers", nargs="+", metavar="classical|NAME=POLICY")
    ap.add_argument("--env", default="dsact/MobileRobot-v7", help="the env version whose reward splits the drives")
    ap.add_argument("--path", default="straight", help="as dsact robot eval --path takes")
    ap.add_argument("--seed", type=int, default=10_000, help="the scenario")
    args = ap.parse_args()
    register()
    if args.env not in gym.registry or gym.registry[args.env].entry_point is not MobileRobotEnv:
        raise SystemExit(f"error: --env {args.env!r} is not one of the robot's env versions")
    weights = gym.registry[args.env].kwargs.get("weights", MobileRobotEnv().weights)
    rows = []
    for spec in args.controllers:
        try:
            name, make, seen = controller_from_spec(spec, path=args.path)
        except (ConfigError, FileNotFoundError, ValueError) as e:
            raise SystemExit(f"error: {e}")
        controller = make()
        drive = run_scenario(controller, args.seed, path=args.path, **seen)
        # the drive's commands (on v8 the base plus the correction) replayed as plain actions
        plain = {k: v for k, v in seen.items() if k != "residual"}
        rows.append((name, drive, terms_of(drive["actions"], weights, args.seed,
                                           {"path": args.path, **plain})))
    used = [t for t in TERMS if any(t in r[2] for r in rows)]
    print(f"{args.env}'s reward, scenario {args.seed}, path {args.path}: the return of each drive by term")
    print("| controller | outcome | time (s) | max lat (m) | " + " | ".join(used) + " | total |")
    print("|---|---|---:|---:|" + "---:|" * (len(used) + 1))
    for name, d, t in rows:
        outcome = "success" if d["success"] else "collision" if d["collision"] else (
            "corridor" if d["left_corridor"] else "timeout")
        print(f"| {name} | {outcome} | {d['time_s']:.1f} | {d['max_lateral_error']:.2f} | "
              + " | ".join(f"{t.get(k, 0.0):.1f}" for k in used) + f" | {t['total']:.1f} |")


if __name__ == "__main__":
    main()
