"""``dsact export``: a policy for deployment, as the numpy runtime's npz or ONNX."""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError


def add_parser(sub) -> None:
    x = sub.add_parser("export", help="export a policy for deployment (numpy runtime or ONNX)")
    x.add_argument("source", type=Path, metavar="POLICY",
                   help="run directory, policy_*.msgpack, "
                        "checkpoints/ckpt_*.msgpack or exported .npz")
    x.add_argument("--format", choices=("npz", "onnx"), default=None,
                   help="npz: for dsact.runtime (numpy only); onnx: for onnxruntime and others"
                        " (default: from --out's extension, else npz)")
    x.add_argument("--which", choices=("final", "best"), default="final",
                   help="with a run directory: which of its policies")
    x.add_argument("--out", type=Path, default=None,
                   help="output file (default: beside the policy, e.g. policy_final.npz)")


def run(args) -> int:
    from ..export import export_npz, export_onnx, load_any, player_info, policy_file
    from ..outputs import check_output_file

    source = policy_file(args.source, args.which)
    fmt = args.format
    if fmt is None:
        fmt = args.out.suffix.lower()[1:] if args.out and args.out.suffix.lower() in (".npz", ".onnx") else "npz"
    base = args.source / f"policy_{args.which}" if args.source.is_dir() else args.source.with_suffix("")
    out = args.out or base.with_suffix(f".{fmt}")
    check_output_file(out, "--out", (f".{fmt}",), inputs=(source,), why=f"--format {fmt}")
    if not source.exists():
        raise ConfigError(f"{source} does not exist; give a run directory, a policy_*.msgpack or"
                          " an exported .npz")
    policy = load_any(args.source, args.which)
    path = (export_npz if fmt == "npz" else export_onnx)(policy, out)
    info = player_info(policy)
    print(f"dsact: wrote {path} ({path.stat().st_size / 1e3:.1f} kB, {fmt}) from"
          f" {info['algo']} on {info['env_id']}", flush=True)
    return 0
