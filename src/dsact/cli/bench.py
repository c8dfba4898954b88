"""``dsact bench``: learner throughput against the roofline, single-observation acting."""

from __future__ import annotations

from .. import registry
from .common import HELP_FORMAT, Parser, positive_float, positive_int


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench", parser_class=Parser, required=True)
    bl = bsub.add_parser("learner", help="update throughput against the matmul roofline",
                         formatter_class=HELP_FORMAT)
    obs = bl.add_mutually_exclusive_group(required=True)
    obs.add_argument("--obs-dim", type=positive_int, help="flat observation size")
    obs.add_argument("--obs-shape", type=positive_int, nargs=3, metavar=("H", "W", "C"),
                     help="image observations (uint8 pixels through the conv encoder)")
    bl.add_argument("--act-dim", type=positive_int, required=True, help="action size")
    bl.add_argument("--seconds", type=positive_float, default=10.0, help="time spent timing")
    bl.add_argument("--algo", default="dsac-t", choices=registry.names(),
                    help="whose update is timed")
    bl.add_argument("--batch-size", type=positive_int, default=256, help="minibatch size")
    for name, what in (("channels", "channels"), ("kernels", "kernel sizes"),
                       ("strides", "strides")):
        bl.add_argument(f"--conv-{name}", type=positive_int, nargs="+", default=None,
                        metavar="N", help=f"with --obs-shape: the conv encoder's {what} per layer"
                        " (default: the paper's; MinAtar's 10x10 takes 16 / 3 / 1)")
    bl.add_argument("--json", action="store_true", help="print the results as one JSON line")
    ba = bsub.add_parser("actor", help="single-observation action throughput (sampling side)",
                         formatter_class=HELP_FORMAT)
    ba.add_argument("--obs-dim", type=positive_int, required=True, help="observation size")
    ba.add_argument("--act-dim", type=positive_int, required=True, help="action size")
    ba.add_argument("--seconds", type=positive_float, default=6.0, help="time spent timing")
    ba.add_argument("--algo", default="dsac-t", choices=registry.names(),
                    help="whose actor is timed")
    ba.add_argument("--env", default=None, metavar="ENV_ID",
                    help="also time this env's step under random actions, for the ratio")
    ba.add_argument("--json", action="store_true", help="print the results as one JSON line")


def run(args) -> int:
    from ..bench import bench_actor, bench_learner, format_result

    if args.bench == "actor":
        if args.env is not None:
            from ..envs import make_env
            make_env(args.env).close()  # a clear error for an unknown id
        res = bench_actor(args.obs_dim, args.act_dim, args.seconds, args.algo, args.env)
        print(format_result(res, args.json), flush=True)
        return 0
    from ..errors import ConfigError

    conv = {f"conv_{k}": tuple(getattr(args, f"conv_{k}")) for k in ("channels", "kernels", "strides")
            if getattr(args, f"conv_{k}") is not None}
    if conv and not args.obs_shape:
        raise ConfigError("--conv-channels / --conv-kernels / --conv-strides shape the encoder"
                          " of image observations: give --obs-shape H W C")
    obs = tuple(args.obs_shape) if args.obs_shape else args.obs_dim
    res = bench_learner(obs, args.act_dim, args.seconds, args.algo, args.batch_size, **conv)
    print(format_result(res, args.json), flush=True)
    return 0
