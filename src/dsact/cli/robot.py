"""``dsact robot``: the mobile-robot application: scenarios evaluated, one drive drawn."""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from .common import HELP_FORMAT, Parser, add_policy_argument, positive_int, which


PATH_HELP = ("straight, curved, a JSON file of (x, y) points, or a path family drawn per"
             " scenario: random (the v4 training family) or heldout (one no policy trains on)")


def add_parser(sub) -> None:
    r = sub.add_parser("robot", help="the mobile-robot application (dsact/MobileRobot-v0)")
    rsub = r.add_subparsers(dest="robot", parser_class=Parser, required=True)
    re_ = rsub.add_parser("eval", help="success and collision rates over seeded scenarios",
                          formatter_class=HELP_FORMAT)
    add_policy_argument(re_, "policy", optional=True)
    re_.add_argument("--controller", choices=("dsac", "classical"), default="dsac",
                     help="dsac: the policy; classical: pure pursuit with a speed loop and"
                          " reactive avoidance")
    re_.add_argument("--scenarios", type=positive_int, default=100,
                     help="scenarios played, seeds FIRST_SEED, FIRST_SEED + 1, ...")
    re_.add_argument("--first-seed", type=int, default=10_000,
                     help="the first scenario's seed (10000+: the test set; 20000+: the"
                          " selection set)")
    re_.add_argument("--path", default="straight", help=PATH_HELP)
    re_.add_argument("--out", type=Path, default=None, help="also write the results here (JSON)")
    re_.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    re_.add_argument("--json", action="store_true", help="print the results as one JSON line")
    re_.add_argument("--no-progress", action="store_true",
                     help="no progress bar over the scenarios")
    perturb_help = ("the plant as a real robot may differ from the simulator, each name once,"
                    " e.g. action_delay=2 obs_noise=0.01 accel_scale=0.7 speed_gain=0.9"
                    " obstacle_speed_change=0.3 (dsact.envs.robot.Perturbation)")
    re_.add_argument("--perturb", nargs="+", default=[], metavar="NAME=VALUE", help=perturb_help)
    rf = rsub.add_parser("figures", help="the paper's figures of one drive: trajectory, state"
                         " curves, key frames, GIF", formatter_class=HELP_FORMAT)
    add_policy_argument(rf, "policy", optional=True)
    rf.add_argument("--controller", choices=("dsac", "classical"), default="dsac",
                    help="dsac: the policy; classical: the pure-pursuit anchor")
    rf.add_argument("--seed", type=int, default=10_000, help="the scenario (as in robot eval)")
    rf.add_argument("--path", default="straight", help=PATH_HELP)
    rf.add_argument("--out", type=Path, default=Path("robot_figures"),
                    help="the folder the figures go into (created if its parent exists)")
    rf.add_argument("--overwrite", action="store_true",
                    help="replace figures of an earlier drive in --out")
    rf.add_argument("--perturb", nargs="+", default=[], metavar="NAME=VALUE", help=perturb_help)


def robot_path(path: str):
    """``--path`` as the robot env takes it, checked now: a name or a JSON file of points,
    long enough for the scenarios' obstacles."""
    from ..envs.robot import MobileRobotEnv

    try:
        MobileRobotEnv(path=path)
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
        if name in out:
            raise ConfigError(f"--perturb names {name} twice; give each perturbation once")
        try:
            out[name] = int(text) if name == "action_delay" else float(text)
        except ValueError:
            kind = "an integer (control steps)" if name == "action_delay" else "a number"
            raise ConfigError(f"--perturb {pair}: {name} must be {kind}; got {text!r}") from None
    try:
        perturbation(out)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"--perturb: {exc}") from None
    return out


def run(args) -> int:
    from ..config import check_seed
    from ..experiments.robot import FIGURE_FILES, evaluate
    from ..runs.outputs import check_output_file, to_json, write_output

    path = robot_path(args.path)
    env = {"path": path, "perturb": robot_perturbation(args.perturb)}
    if args.robot == "figures":
        from ..experiments.robot import drive_figures
        check_seed(args.seed, "--seed")
        if args.out.exists() and not args.out.is_dir():
            raise ConfigError(f"--out {args.out} is a file; robot figures writes a folder of"
                              " figures: give a folder name")
        if not args.out.exists() and not args.out.parent.is_dir():
            raise ConfigError(f"cannot write {args.out} (--out): the directory"
                              f" {args.out.parent} does not exist; create it first")
        if args.out.is_dir():
            for name in FIGURE_FILES.values():
                check_output_file(args.out / name, "--out", overwrite=args.overwrite)
        controller, source, seen = _robot_controller(args)
        env.update(seen)
        args.out.mkdir(exist_ok=True)
        res = drive_figures(controller, args.out, args.seed, title=args.controller, **env)
        print(f"{source}, scenario {args.seed}: {res['outcome']} at {res['time_s']:.1f} s; wrote"
              f" {res['trajectory']}, {res['states']}, {res['keyframes']}, {res['gif']}", flush=True)
        return 0
    check_seed(args.first_seed, "--first-seed")
    if args.out is not None:
        check_output_file(args.out, "--out", (".json",), overwrite=args.overwrite)
    controller, source, seen = _robot_controller(args)
    env.update(seen)
    res = {"controller": args.controller, "policy": source, "path": args.path,
           "perturb": env["perturb"],
           **evaluate(controller, args.scenarios, args.first_seed,
                      progress=not (args.no_progress or args.json), **env)}
    if args.out is not None:
        write_output(args.out, to_json(res, indent=1) + "\n")
    if args.json:
        print(to_json(res), flush=True)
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
    """``(controller(obs, env) -> action, description, observation)`` for --controller
    dsac|classical; ``observation``: the env settings the policy's observation needs (its
    env version's preview of the path; a residual policy's controller adds the classical
    command itself)."""
    from ..experiments.robot import (PurePursuit, drive_settings, load_robot_policy,
                                     policy_controller)

    if args.controller == "classical":
        return PurePursuit(), "classical (pure pursuit + reactive avoidance)", {}
    if args.policy is None:
        raise ConfigError("--controller dsac needs a POLICY (a run directory, a"
                          " policy_*.msgpack or an exported .npz)")
    act, seen = load_robot_policy(args.policy, which(args, args.policy), path=args.path)
    env_kwargs, residual = drive_settings(seen)
    return policy_controller(act, residual), str(args.policy), env_kwargs
