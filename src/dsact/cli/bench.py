"""``dsact bench``: learner throughput against the roofline, single-observation acting."""

from __future__ import annotations

from .. import registry
from ..config import ConfigError
from .common import Parser


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench", parser_class=Parser, required=True)
    bl = bsub.add_parser("learner", help="update throughput against the matmul roofline")
    obs = bl.add_mutually_exclusive_group(required=True)
    obs.add_argument("--obs-dim", type=int, help="flat observation size")
    obs.add_argument("--obs-shape", type=int, nargs=3, metavar=("H", "W", "C"),
                     help="image observations (uint8 pixels through the conv encoder)")
    bl.add_argument("--act-dim", type=int, required=True)
    bl.add_argument("--seconds", type=float, default=10.0)
    bl.add_argument("--algo", default="dsac-t", choices=registry.names())
    bl.add_argument("--batch-size", type=int, default=256)
    bl.add_argument("--json", action="store_true")
    ba = bsub.add_parser("actor", help="single-observation action throughput (sampling side)")
    ba.add_argument("--obs-dim", type=int, required=True)
    ba.add_argument("--act-dim", type=int, required=True)
    ba.add_argument("--seconds", type=float, default=6.0)
    ba.add_argument("--algo", default="dsac-t", choices=registry.names())
    ba.add_argument("--env", default=None, metavar="ENV_ID",
                    help="also time this env's step under random actions, for the ratio")
    ba.add_argument("--json", action="store_true")


def run(args) -> int:
    from ..bench import bench_actor, bench_learner, format_result

    if args.bench == "actor":
        if args.obs_dim < 1 or args.act_dim < 1 or args.seconds <= 0:
            raise ConfigError("--obs-dim, --act-dim and --seconds must be positive")
        if args.env is not None:
            from ..envs import make_env
            make_env(args.env).close()  # a clear error for an unknown id
        res = bench_actor(args.obs_dim, args.act_dim, args.seconds, args.algo, args.env)
        print(format_result(res, args.json), flush=True)
        return 0
    obs = tuple(args.obs_shape) if args.obs_shape else args.obs_dim
    if min(obs if args.obs_shape else (obs,)) < 1 or args.act_dim < 1 or args.batch_size < 1 or args.seconds <= 0:
        raise ConfigError("--obs-dim (or --obs-shape), --act-dim, --batch-size and --seconds"
                          " must be positive")
    res = bench_learner(obs, args.act_dim, args.seconds, args.algo, args.batch_size)
    print(format_result(res, args.json), flush=True)
    return 0
