"""``dsact robot``: the mobile-robot application: scenarios evaluated, one drive drawn."""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from .common import Parser


def add_parser(sub) -> None:
    r = sub.add_parser("robot", help="the mobile-robot application (dsact/MobileRobot-v0)")
    rsub = r.add_subparsers(dest="robot", parser_class=Parser, required=True)
    re_ = rsub.add_parser("eval", help="success and collision rates over seeded scenarios")
    re_.add_argument("policy", nargs="?", type=Path, default=None, metavar="POLICY",
                     help="run directory, policy_*.msgpack, "
                          "checkpoints/ckpt_*.msgpack or exported .npz"
                     " (for --controller dsac)")
    re_.add_argument("--controller", choices=("dsac", "classical"), default="dsac",
                     help="dsac: the policy; classical: pure pursuit with a speed loop and"
                          " reactive avoidance")
    re_.add_argument("--scenarios", type=int, default=100)
    re_.add_argument("--first-seed", type=int, default=10_000)
    re_.add_argument("--path", default="straight", help="straight, curved or a JSON file of points")
    re_.add_argument("--out", type=Path, default=None, help="also write the results here (JSON)")
    re_.add_argument("--json", action="store_true")
    perturb_help = ("the plant as a real robot may differ from the simulator, e.g."
                    " action_delay=2 obs_noise=0.01 accel_scale=0.7 speed_gain=0.9"
                    " obstacle_speed_change=0.3 (dsact.envs.robot.Perturbation)")
    re_.add_argument("--perturb", nargs="+", default=[], metavar="NAME=VALUE", help=perturb_help)
    rf = rsub.add_parser("figures", help="the paper's figures of one drive: trajectory, state"
                         " curves, key frames, GIF")
    rf.add_argument("policy", nargs="?", type=Path, default=None, metavar="POLICY")
    rf.add_argument("--controller", choices=("dsac", "classical"), default="dsac")
    rf.add_argument("--seed", type=int, default=10_000, help="the scenario (as in robot eval)")
    rf.add_argument("--path", default="straight")
    rf.add_argument("--out", type=Path, default=Path("robot_figures"))
    rf.add_argument("--perturb", nargs="+", default=[], metavar="NAME=VALUE", help=perturb_help)


def robot_path(path: str):
    """``--path`` as the robot env takes it, checked now: a name or a JSON file of points."""
    from ..envs.robot import make_path

    try:
        make_path(path)
    except (ValueError, TypeError, OSError) as exc:
        raise ConfigError(f"--path {path}: {exc}") from None
    return path


def robot_perturbation(pairs: list[str]) -> dict:
    """``--perturb NAME=VALUE ...`` as the env's ``perturb`` mapping, checked now."""
    from ..envs.robot import perturbation

    out = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep:
            raise ConfigError(f"--perturb {pair}: expected NAME=VALUE")
        try:
            out[name] = int(text) if name == "action_delay" else float(text)
        except ValueError:
            raise ConfigError(f"--perturb {pair}: {text!r} is not a number") from None
    try:
        perturbation(out)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"--perturb: {exc}") from None
    return out


def run(args) -> int:
    import json

    from ..config import check_seed
    from ..experiments.robot import evaluate
    from ..outputs import check_output_file

    path = robot_path(args.path)
    env = {"path": path, "perturb": robot_perturbation(args.perturb)}
    if args.robot == "figures":
        from ..experiments.robot import drive_figures
        check_seed(args.seed, "--seed")
        if args.out.exists() and not args.out.is_dir():
            raise ConfigError(f"--out {args.out} is a file; robot figures writes a folder of"
                              " figures: give a folder name")
        check_output_file(args.out / "trajectory.png", "--out") if args.out.is_dir() else None
        controller, source = _robot_controller(args)
        res = drive_figures(controller, args.out, args.seed, title=args.controller, **env)
        print(f"{source}, scenario {args.seed}: {res['outcome']} at {res['time_s']:.1f} s; wrote"
              f" {res['trajectory']}, {res['states']}, {res['keyframes']}, {res['gif']}", flush=True)
        return 0
    if args.scenarios < 1:
        raise ConfigError(f"--scenarios must be a positive integer; got {args.scenarios}")
    check_seed(args.first_seed, "--first-seed")
    if args.out is not None:
        check_output_file(args.out, "--out", (".json",))
    controller, source = _robot_controller(args)
    res = {"controller": args.controller, "policy": source, "path": args.path,
           "perturb": env["perturb"], **evaluate(controller, args.scenarios, args.first_seed, **env)}
    if args.out is not None:
        args.out.write_text(json.dumps(res, indent=1) + "\n")
    if args.json:
        print(json.dumps(res), flush=True)
    else:
        under = "".join(f", {k}={v}" for k, v in env["perturb"].items())
        print(f"{args.controller} on {args.scenarios} scenarios ({args.path} path{under}): success"
              f" {res['success_rate']:.2f}, collision {res['collision_rate']:.2f}, corridor left"
              f" {res['left_corridor_rate']:.2f}, timeout {res['timeout_rate']:.2f}; lateral error"
              f" mean {res['mean_lateral_error_m']:.3f} m, max {res['max_lateral_error_m']:.3f} m;"
              f" speed error on free stretches {res['mean_free_speed_error_m_s']:.3f} m/s; time"
              f" to complete {res['mean_time_to_complete_s']:.1f} s; back on the path (within"
              f" 0.1 m) at the end {res['rejoined_rate']:.2f}; action rates"
              f" {res['accel_rate_m_s3']:.2f} m/s^3 and {res['angular_accel_rate_rad_s3']:.2f}"
              f" rad/s^3, at a bound {res['at_bound_share']:.2f} of the time", flush=True)
    return 0


def _robot_controller(args):
    """``(controller(obs, env) -> action, description)`` for --controller dsac|classical."""
    from ..experiments.robot import PurePursuit, check_robot_policy, policy_controller
    from ..export import load_any

    if args.controller == "classical":
        return PurePursuit(), "classical (pure pursuit + reactive avoidance)"
    if args.policy is None:
        raise ConfigError("--controller dsac needs a POLICY (a run directory, a"
                          " policy_*.msgpack or an exported .npz)")
    act = load_any(args.policy)
    check_robot_policy(act, args.policy, path=args.path)
    return policy_controller(act), str(args.policy)
