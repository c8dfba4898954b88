"""``dsact deploy``: per-action latency (``bench``) and a real-time drive of the robot (``run``)."""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from .common import HELP_FORMAT, Parser, add_policy_argument, positive_float, positive_int, which
from .robot import robot_path

MIN_HZ, MAX_HZ = 1.0, 1000.0  # dsact deploy run: control rates a cycle can keep to


def add_parser(sub) -> None:
    d = sub.add_parser("deploy", help="deployment runtimes")
    dsub = d.add_subparsers(dest="deploy", parser_class=Parser, required=True)
    db = dsub.add_parser("bench", help="per-action latency on one core: numpy runtime and ONNX",
                         formatter_class=HELP_FORMAT)
    add_policy_argument(db)
    db.add_argument("--calls", type=positive_int, default=10_000,
                    help="actions timed per runtime (at least 1000, for a p99)")
    db.add_argument("--json", action="store_true", help="print the results as one JSON line")
    dr = dsub.add_parser("run", help="drive the robot env in real time with the numpy runtime",
                         formatter_class=HELP_FORMAT)
    add_policy_argument(dr)
    dr.add_argument("--hz", type=positive_float, default=None,
                    help="control rate: each cycle steps the simulated robot 1/hz s, so"
                         " simulated time runs as wall time (default: the env's 50 Hz, the"
                         f" rate policies are trained at; {MIN_HZ:g} to {MAX_HZ:g})")
    dr.add_argument("--seconds", type=positive_float, default=None,
                    help="stop after this many seconds (simulated = wall time; default: one drive)")
    dr.add_argument("--seed", type=int, default=10_000, help="the scenario (as in robot eval)")
    dr.add_argument("--path", default="straight",
                    help="straight, curved or a JSON file of (x, y) points")
    dr.add_argument("--json", action="store_true", help="print the results as one JSON line")


def run(args) -> int:
    from ..experiments.realtime import run_realtime
    from ..policy.deploy import bench_deploy, format_result
    from ..runs.outputs import to_json

    chosen = which(args, args.source)
    if args.deploy == "run":
        if args.hz is not None and not MIN_HZ <= args.hz <= MAX_HZ:
            raise ConfigError(f"--hz must be between {MIN_HZ:g} and {MAX_HZ:g} (a cycle's action,"
                              f" step and wake-up must fit in its period); got {args.hz:g}")
        path = robot_path(args.path)
        res = run_realtime(args.source, args.hz, args.seconds, args.seed, path, chosen)
        print(to_json(res) if args.json else (
            f"{res['cycles']} cycles at {res['hz']:g} Hz: {res['missed_deadlines']} missed"
            f" deadlines (periods over {res['late_after_ms']} ms); action latency median"
            f" {res['action_median_ms']} ms, p99 {res['action_p99_ms']} ms; cycle jitter"
            f" {res['jitter_ms']} ms (longest period {res['max_period_ms']} ms); drive:"
            f" {res['outcome']} after {res['drive_s']} s"
            + (f" (the policy was trained at {res['trained_hz']:g} Hz)"
               if res["hz"] != res["trained_hz"] else "")), flush=True)
        return 0
    if args.calls < 1000:
        raise ConfigError(f"--calls must be at least 1000 for a p99; got {args.calls}")
    res = bench_deploy(args.source, args.calls, chosen)
    if Path(args.source).suffix.lower() != ".onnx":
        from ..experiments.realtime import residual_cycle_latency

        res.update(residual_cycle_latency(args.source, args.calls, chosen))
    print(to_json(res) if args.json else format_result(res), flush=True)
    return 0
