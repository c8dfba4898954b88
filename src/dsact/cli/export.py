"""``dsact export``: a policy for deployment, as the numpy runtime's npz or ONNX."""

from __future__ import annotations

from pathlib import Path

from .common import HELP_FORMAT, add_policy_argument, which


def add_parser(sub) -> None:
    x = sub.add_parser("export", help="export a policy for deployment (numpy runtime or ONNX)",
                       formatter_class=HELP_FORMAT)
    add_policy_argument(x)
    x.add_argument("--format", choices=("npz", "onnx"), default=None,
                   help="npz: for dsact.policy.runtime (numpy only); onnx: for onnxruntime and others"
                        " (default: from --out's extension, else npz)")
    x.add_argument("--out", type=Path, default=None,
                   help="output file (default: beside the policy, e.g. policy_final.npz)")
    x.add_argument("--overwrite", action="store_true",
                   help="replace the output file if it exists (the input never)")


def run(args) -> int:
    from ..policy.export import export_npz, export_onnx, load_any, player_info, policy_file
    from ..runs.outputs import check_output_file

    chosen = which(args, args.source)
    source = policy_file(args.source, chosen)
    fmt = args.format
    if fmt is None:
        fmt = args.out.suffix.lower()[1:] if args.out and args.out.suffix.lower() in (".npz", ".onnx") else "npz"
    base = args.source / f"policy_{chosen}" if args.source.is_dir() else args.source.with_suffix("")
    out = args.out or base.with_suffix(f".{fmt}")
    check_output_file(out, "--out" if args.out else "the default output", (f".{fmt}",),
                      inputs=(source,), why=f"--format {fmt}", overwrite=args.overwrite)
    policy = load_any(args.source, chosen)
    path = (export_npz if fmt == "npz" else export_onnx)(policy, out)
    info = player_info(policy)
    print(f"dsact: wrote {path} ({path.stat().st_size / 1e3:.1f} kB, {fmt}) from"
          f" {info['algo']} on {info['env_id']}", flush=True)
    return 0
