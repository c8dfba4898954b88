"""The ``dsact`` command: ``train``, ``eval``, ``export``, ``deploy``, ``bench`` and ``suite``.

Every field of :class:`RunConfig` and of the algorithm config classes is a ``train`` flag
(``--critic-lr 3e-4``, ``--no-twin-critics``), with its docstring as help, grouped by which
algorithms read it; a flag the chosen ``--algo`` does not read is refused. Bad input -- an
unknown option, an unknown env id, a discrete or unbounded action space, a non-positive
count -- prints ONE line ``dsact: error: ...`` and exits with code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from . import registry
from .config import (OFF_POLICY_RUN_FIELDS, OLD_ALPHA_SWITCH, ON_POLICY_RUN_FIELDS,
                     PROTOCOL_PRESETS, ConfigError, RunConfig, algo_config_classes, field_docs)

EXIT_USAGE = 2
MIN_HZ, MAX_HZ = 1.0, 1000.0  # dsact deploy run: control rates a cycle can keep to


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line and exit 2."""

    def error(self, message):  # noqa: D401 - argparse API
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _preset_defaults(name: str, default) -> str:
    """'; --algo dsacv1, ddpg: False' for the presets that change this field's default."""
    by_value: dict[str, list[str]] = {}
    tables = (("--algo", {n: s.preset for n, s in registry.ALGORITHMS.items()}),
              ("--protocol", PROTOCOL_PRESETS))
    for flag, table in tables:
        for preset, values in table.items():
            if name in values and values[name] != default:
                by_value.setdefault(f"{flag} {{}}: {values[name]}", []).append(preset)
    return "".join(f"; {text.format(', '.join(names))}" for text, names in by_value.items())


def _readers_label(classes: tuple[type, ...]) -> str:
    """Who reads a field, in few words: 'every algorithm but trpo', 'the off-policy
    algorithms', 'sac, rac-sac', 'the DSAC family (dsac-t, dsacv1, ...)'."""
    names = [n for n, s in registry.ALGORITHMS.items() if s.config in classes]
    missing = [n for n in registry.names() if n not in names]
    if not missing:
        return "every algorithm"
    if names == registry.names(on_policy=False):
        return "the off-policy algorithms"
    if len(missing) <= 2:
        return "every algorithm but " + ", ".join(missing)
    if len(classes) == 1 and len(names) > 2:
        return f"the {registry.get(names[0]).family.upper()} family ({', '.join(names)})"
    return ", ".join(names)


def _flag_groups() -> list[tuple[str, list[dataclasses.Field], type]]:
    """(title, fields, class each is taken from): run settings, then algorithm settings by
    the set of algorithms that read them."""
    run_fields = [f for f in dataclasses.fields(RunConfig) if f.name not in ("progress", "tensorboard")]
    groups = [
        ("run settings (every algorithm)",
         [f for f in run_fields if f.name not in OFF_POLICY_RUN_FIELDS + ON_POLICY_RUN_FIELDS],
         RunConfig),
        (f"off-policy run settings ({', '.join(registry.names(on_policy=False))})",
         [f for f in run_fields if f.name in OFF_POLICY_RUN_FIELDS], RunConfig),
        (f"on-policy run settings ({', '.join(registry.names(on_policy=True))})",
         [f for f in run_fields if f.name in ON_POLICY_RUN_FIELDS], RunConfig),
    ]
    classes = algo_config_classes()
    by_readers: dict[tuple, list] = {}
    owner: dict[str, type] = {}
    for cls in classes:
        for f in dataclasses.fields(cls):
            if f.name in owner:
                continue
            owner[f.name] = cls
            readers = tuple(c for c in classes if f.name in {g.name for g in dataclasses.fields(c)})
            by_readers.setdefault(readers, []).append(f)
    for readers, flds in by_readers.items():
        title = f"algorithm settings ({_readers_label(readers)})"
        groups.append((title, flds, readers[0]))
    return groups


def _algo_help() -> str:
    return "algorithm: " + "; ".join(f"{n} ({s.summary})" for n, s in registry.ALGORITHMS.items())


def _add_config_flags(p: argparse.ArgumentParser) -> None:
    for title, flds, cls in _flag_groups():
        group = p.add_argument_group(title)
        docs = field_docs(cls)
        for f in flds:
            names = [f"--{f.name.replace('_', '-')}"] + (["--env"] if f.name == "env_id" else [])
            kind = str(f.type).replace(" | None", "")
            default = f.default if f.default is not dataclasses.MISSING else None
            doc = _algo_help() if f.name == "algo" else docs.get(f.name, "")
            help_ = f"{doc} (default: {default}{_preset_defaults(f.name, default)})".strip()
            kw = dict(dest=f.name, default=argparse.SUPPRESS, help=help_.replace("%", "%%"))
            if kind == "bool":
                group.add_argument(*names, action=argparse.BooleanOptionalAction, **kw)
            elif kind.startswith("tuple"):
                group.add_argument(*names, type=int, nargs="+", metavar="N", **kw)
            else:
                group.add_argument(*names, type={"int": int, "float": float, "str": str}[kind], **kw)
    # the boolean flags that init_alpha_scaling replaced, in the meaning they had
    for on in (True, False):
        p.add_argument(f"--{'' if on else 'no-'}alpha-follows-reward-scale",
                       dest="init_alpha_scaling", action="store_const",
                       const=OLD_ALPHA_SWITCH[on], default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="dsact", description="DSAC-T in JAX: train, evaluate, benchmark.")
    p.add_argument("--version", action="version", version=f"dsact {__version__}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, required=True)

    t = sub.add_parser("train", help="train an agent and write a run directory")
    _add_config_flags(t)
    t.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue RUN_DIR from its newest complete checkpoint (with --iterations:"
                        " the new total)")
    t.add_argument("--overwrite", action="store_true",
                   help="delete what the run directory holds and start a new run there"
                        " (without it, a non-empty run directory is refused)")

    e = sub.add_parser("eval", help="evaluate a saved policy on its env")
    e.add_argument("run_dir", type=Path, metavar="POLICY",
                   help="run directory, policy_*.msgpack or exported .npz")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--which", choices=("final", "best"), default="final")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--render-video", type=Path, default=None, metavar="FILE",
                   help="write the first episode as an animated GIF (FILE must end in .gif)")
    e.add_argument("--json", action="store_true")

    x = sub.add_parser("export", help="export a policy for deployment (numpy runtime or ONNX)")
    x.add_argument("source", type=Path, metavar="POLICY",
                   help="run directory, policy_*.msgpack or exported .npz")
    x.add_argument("--format", choices=("npz", "onnx"), default=None,
                   help="npz: for dsact.runtime (numpy only); onnx: for onnxruntime and others"
                        " (default: from --out's extension, else npz)")
    x.add_argument("--which", choices=("final", "best"), default="final",
                   help="with a run directory: which of its policies")
    x.add_argument("--out", type=Path, default=None,
                   help="output file (default: beside the policy, e.g. policy_final.npz)")

    r = sub.add_parser("robot", help="the mobile-robot application (dsact/MobileRobot-v0)")
    rsub = r.add_subparsers(dest="robot", parser_class=_Parser, required=True)
    re_ = rsub.add_parser("eval", help="success and collision rates over seeded scenarios")
    re_.add_argument("policy", nargs="?", type=Path, default=None, metavar="POLICY",
                     help="run directory, policy_*.msgpack or exported .npz (for --controller dsac)")
    re_.add_argument("--controller", choices=("dsac", "classical"), default="dsac",
                     help="dsac: the policy; classical: pure pursuit with a speed loop and"
                          " reactive avoidance")
    re_.add_argument("--scenarios", type=int, default=100)
    re_.add_argument("--first-seed", type=int, default=10_000)
    re_.add_argument("--path", default="straight", help="straight, curved or a JSON file of points")
    re_.add_argument("--out", type=Path, default=None, help="also write the results here (JSON)")
    re_.add_argument("--json", action="store_true")
    rf = rsub.add_parser("figures", help="the paper's figures of one drive: trajectory, state"
                         " curves, key frames, GIF")
    rf.add_argument("policy", nargs="?", type=Path, default=None, metavar="POLICY")
    rf.add_argument("--controller", choices=("dsac", "classical"), default="dsac")
    rf.add_argument("--seed", type=int, default=10_000, help="the scenario (as in robot eval)")
    rf.add_argument("--path", default="straight")
    rf.add_argument("--out", type=Path, default=Path("robot_figures"))

    d = sub.add_parser("deploy", help="deployment runtimes")
    dsub = d.add_subparsers(dest="deploy", parser_class=_Parser, required=True)
    db = dsub.add_parser("bench", help="per-action latency on one core: numpy runtime and ONNX")
    db.add_argument("source", type=Path, metavar="POLICY",
                    help="run directory, policy_*.msgpack or exported .npz")
    db.add_argument("--which", choices=("final", "best"), default="final")
    db.add_argument("--calls", type=int, default=10_000)
    db.add_argument("--json", action="store_true")
    dr = dsub.add_parser("run", help="drive the robot env in real time with the numpy runtime")
    dr.add_argument("source", type=Path, metavar="POLICY",
                    help="run directory, policy_*.msgpack or exported .npz")
    dr.add_argument("--which", choices=("final", "best"), default="final")
    dr.add_argument("--hz", type=float, default=None,
                    help="control rate: each cycle steps the simulated robot 1/hz s, so"
                         " simulated time runs as wall time (default: the env's 50 Hz, the"
                         f" rate policies are trained at; {MIN_HZ:g} to {MAX_HZ:g})")
    dr.add_argument("--seconds", type=float, default=None,
                    help="stop after this many seconds (simulated = wall time; default: one drive)")
    dr.add_argument("--seed", type=int, default=10_000)
    dr.add_argument("--path", default="straight")
    dr.add_argument("--json", action="store_true")

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench", parser_class=_Parser, required=True)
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

    s = sub.add_parser("suite", help="the paper's experiments: tasks, sweeps, reports")
    ssub = s.add_subparsers(dest="suite", parser_class=_Parser, required=True)
    st = ssub.add_parser("tasks", help="list the task registry")
    st.add_argument("--json", action="store_true")
    sr = ssub.add_parser("run", help="run (or continue) an experiment's sweep")
    sr.add_argument("experiment", help="benchmark, bias, ablation-stability,"
                    " ablation-reward-scale or cost")
    sr.add_argument("--tasks", nargs="+", default=None, help="task names (default: the experiment's)")
    sr.add_argument("--algos", nargs="+", default=None, help="algo names (default: the experiment's)")
    sr.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="default: the paper's 12345 22345 32345 42345 52345")
    sr.add_argument("--iterations", type=int, default=None, help="per run (default: 1,500,000)")
    sr.add_argument("--eval-every", type=int, default=None,
                    help="default: iterations / 50, at most 2,500")
    sr.add_argument("--jobs", type=int, default=1, help="runs at a time (processes)")
    sr.add_argument("--out", type=Path, default=None, help="default: runs/suite-EXPERIMENT")
    sr.add_argument("--dry-run", action="store_true", help="list the runs and their status only")
    sr.add_argument("--train-args", default="", metavar="'FLAGS'",
                    help="extra `dsact train` flags for every run, in one quoted string")
    sp = ssub.add_parser("report", help="tables and figures of a sweep directory")
    sp.add_argument("directory", type=Path)
    return p


def main(argv: list[str] | None = None) -> int:
    from .runtime import PolicyFileError
    from .serialization import FileFormatError

    try:
        args = build_parser().parse_args(argv)
        if args.command == "train":
            return _train(args)
        if args.command == "eval":
            return _eval(args)
        if args.command == "suite":
            return _suite(args)
        if args.command == "export":
            return _export(args)
        if args.command == "deploy":
            return _deploy(args)
        if args.command == "robot":
            return _robot(args)
        return _bench(args)
    except (_UsageError, ConfigError, FileFormatError, PolicyFileError) as exc:
        print(f"dsact: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("dsact: interrupted", file=sys.stderr)
        return 130


def _train_settings(args) -> dict:
    """The ``train`` flags given, as :func:`dsact.config.build_config` settings."""
    settings = {k: v for k, v in vars(args).items()
                if k not in ("command", "no_progress", "no_tensorboard", "resume", "overwrite")}
    settings["progress"] = not args.no_progress
    settings["tensorboard"] = not args.no_tensorboard
    return settings


def _train(args) -> int:
    from .api import DSACT

    if args.resume is not None:
        return _resume(args)
    settings = _train_settings(args)
    model = DSACT(settings.pop("env_id", RunConfig.env_id), overwrite=args.overwrite, **settings)
    model.setup()  # validates the env and claims the run directory before the banner
    rc = model.config.run
    if registry.get(rc.algo).on_policy:
        protocol = f"batches of {rc.rollout_steps} env steps, minibatch {rc.batch_size}"
    else:
        warm = model.warmup_steps_left
        why = (f": --warmup {rc.warmup} raised to one minibatch (--batch-size {rc.batch_size})"
               if rc.warmup < rc.batch_size else
               f": --warmup {rc.warmup} rounded up to steps of all {rc.num_envs} envs"
               if warm != rc.warmup else "")
        protocol = f"{rc.samples_per_iteration} samples/iteration, warm-up {warm}{why}"
    print(f"dsact: training {rc.algo} on {rc.env_id} for {rc.iterations} iterations "
          f"({protocol}) -> {model.run_dir}", flush=True)

    t0 = time.perf_counter()
    code = _guarded_run(lambda: model.learn(iterations=rc.iterations, callback=_report), model.close,
                        model.run_dir)
    if code is not None:
        return code
    wall = time.perf_counter() - t0
    last = model.history[-1]
    print(f"dsact: done in {wall:.1f} s; final eval return {last['eval_return_mean']:.2f};"
          f" curve: {model.run_dir / 'learning_curve.png'}", flush=True)
    return 0


def _report(info) -> None:
    """One line per evaluation, printed above the progress bar."""
    from tqdm.auto import tqdm

    if "eval_return_mean" in info:
        tqdm.write(f"iteration {info['iteration']:>8}  env steps {info['env_steps']:>9}  "
                   f"eval return {info['eval_return_mean']:10.2f} +- {info['eval_return_std']:.2f}"
                   f"  wall {info['wall_s']:.0f} s")
    if "checkpoint" in info:
        c = info["checkpoint"]
        held = (f"with the replay buffer ({c['buffer_transitions']} transitions)"
                if c["buffer_transitions"] else "without the replay buffer")
        tqdm.write(f"checkpoint {c['path']}: {c['bytes'] / 1e6:.1f} MB {held},"
                   f" written in {c['seconds']:.1f} s")


def _guarded_run(run, close, run_dir) -> int | None:
    """Run training; on divergence or a stopping signal print one line and return the exit
    code (1 or 130); None when training completed. ``close`` runs in every case."""
    from .errors import CheckpointWriteError, TrainingDivergedError, TrainingInterrupted

    try:
        run()
    except (TrainingDivergedError, CheckpointWriteError) as exc:
        print(f"dsact: error: {exc}", file=sys.stderr)
        return 1
    except TrainingInterrupted as exc:
        print(f"dsact: stopped by {exc.signal_name}; checkpoint {exc.checkpoint}; continue with"
              f" `dsact train --resume {run_dir}`", file=sys.stderr)
        return 130
    finally:
        close()
    return None


def _resume(args) -> int:
    from .api import DSACT

    extra = sorted(k for k in vars(args) if k not in (
        "command", "no_progress", "no_tensorboard", "resume", "iterations", "overwrite")) + (
        ["overwrite"] if args.overwrite else [])
    if extra:
        raise ConfigError(f"--resume takes only --iterations; the run's config.json fixes the rest"
                          f" (got {', '.join('--' + k.replace('_', '-') for k in extra)})")
    t0 = time.perf_counter()
    model = DSACT.resume(args.resume, getattr(args, "iterations", None))
    total = model.config.run.iterations
    print(f"dsact: resuming {args.resume} from {model.resumed_from.name} (iteration"
          f" {model.iteration}) to {total} iterations; loaded in"
          f" {time.perf_counter() - t0:.2f} s", flush=True)
    more = total - model.iteration
    if more == 0:
        model.close()
        print(f"dsact: {args.resume} is already at {total} iterations; nothing to train"
              " (give a larger --iterations to go on)", flush=True)
        return 0
    code = _guarded_run(lambda: model.learn(iterations=more, callback=_report), model.close,
                        args.resume)
    if code is not None:
        return code
    last = model.history[-1] if model.history else {}
    print(f"dsact: done; final eval return {last.get('eval_return_mean', float('nan')):.2f}", flush=True)
    return 0


def _eval(args) -> int:
    import json

    import numpy as np

    from .api import evaluate_policy
    from .config import check_seed
    from .envs import make_run_env
    from .export import load_any, player_env_config, player_info, policy_file
    from .outputs import check_output_file

    if args.episodes < 1:
        raise ConfigError(f"--episodes must be a positive integer; got {args.episodes}")
    check_seed(args.seed, "--seed")
    if args.render_video is not None:
        check_output_file(args.render_video, "--render-video", (".gif",))
    source = args.run_dir
    if not source.exists():
        raise ConfigError(f"{source} does not exist; give a run directory, a policy_*.msgpack or"
                          " an exported .npz")
    if source.is_dir() and not (source / "config.json").is_file():
        raise ConfigError(f"{source} is not a run directory (it has no config.json)")
    act = load_any(source, args.which)
    info = player_info(act)
    env_id = info["env_id"]
    rc = player_env_config(info, source)
    if info["env_settings"].get("env_backend", "gymnasium") != "gymnasium":
        print(f"dsact: note: {source} was trained on {info['env_settings']['env_backend']}'s"
              f" {env_id}; dsact eval plays gymnasium's, whose episodes may differ (CarRacing:"
              " other tracks)", file=sys.stderr, flush=True)
    written = 0
    if args.render_video is not None:
        frames = []
        env = make_run_env(rc, render_mode="rgb_array")
        evaluate_policy(act, env, 1, args.seed, on_frame=lambda t: frames.append(env.render()))
        env.close()
        written = _write_gif(args.render_video, frames)
    returns = evaluate_policy(act, None, args.episodes, args.seed, return_episode_rewards=True)
    path = policy_file(source, args.which)
    res = {"run_dir": str(source), "policy": path.name, "env_id": env_id,
           "episodes": args.episodes, "return_mean": float(np.mean(returns)),
           "return_std": float(np.std(returns)), "returns": [float(r) for r in returns]}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{env_id}: {args.episodes} episodes, return {res['return_mean']:.2f} +-"
              f" {res['return_std']:.2f} ({path})")
        if written:
            print(f"video: {args.render_video} ({written} frames)")
    return 0


def _write_gif(path: Path, frames) -> int:
    """Write every second frame (25 fps) as an animated GIF; returns the frames the file
    holds (read back: the GIF writer merges identical consecutive frames)."""
    from PIL import Image

    if not frames:
        raise ConfigError("the env rendered no frames")
    images = [Image.fromarray(f) for f in frames[::2]]
    images[0].save(path, save_all=True, append_images=images[1:], duration=40, loop=0)
    with Image.open(path) as gif:
        return gif.n_frames


def _export(args) -> int:
    from .export import export_npz, export_onnx, load_any, player_info, policy_file
    from .outputs import check_output_file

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


def _deploy(args) -> int:
    import json

    from .deploy import bench_deploy, format_result, run_realtime

    if args.deploy == "run":
        if args.hz is not None and not MIN_HZ <= args.hz <= MAX_HZ:
            raise ConfigError(f"--hz must be between {MIN_HZ:g} and {MAX_HZ:g} (a cycle's action,"
                              f" step and wake-up must fit in its period); got {args.hz:g}")
        if args.seconds is not None and not args.seconds > 0:
            raise ConfigError(f"--seconds must be positive; got {args.seconds:g}")
        path = _robot_path(args.path)
        res = run_realtime(args.source, args.hz, args.seconds, args.seed, path, args.which)
        print(json.dumps(res) if args.json else (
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
    res = bench_deploy(args.source, args.calls, args.which)
    print(json.dumps(res) if args.json else format_result(res), flush=True)
    return 0


def _robot_path(path: str):
    """``--path`` as the robot env takes it, checked now: a name or a JSON file of points."""
    from .envs.robot import make_path

    try:
        make_path(path)
    except (ValueError, TypeError, OSError) as exc:
        raise ConfigError(f"--path {path}: {exc}") from None
    return path


def _robot(args) -> int:
    import json

    from .config import check_seed
    from .experiments.robot import evaluate
    from .outputs import check_output_file

    path = _robot_path(args.path)
    if args.robot == "figures":
        from .experiments.robot import drive_figures
        check_seed(args.seed, "--seed")
        if args.out.exists() and not args.out.is_dir():
            raise ConfigError(f"--out {args.out} is a file; robot figures writes a folder of"
                              " figures: give a folder name")
        check_output_file(args.out / "trajectory.png", "--out") if args.out.is_dir() else None
        controller, source = _robot_controller(args)
        res = drive_figures(controller, args.out, args.seed, title=args.controller, path=path)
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
           **evaluate(controller, args.scenarios, args.first_seed, path=path)}
    if args.out is not None:
        args.out.write_text(json.dumps(res, indent=1) + "\n")
    if args.json:
        print(json.dumps(res), flush=True)
    else:
        print(f"{args.controller} on {args.scenarios} scenarios ({args.path} path): success"
              f" {res['success_rate']:.2f}, collision {res['collision_rate']:.2f}, corridor left"
              f" {res['left_corridor_rate']:.2f}, timeout {res['timeout_rate']:.2f}; lateral error"
              f" mean {res['mean_lateral_error_m']:.3f} m, max {res['max_lateral_error_m']:.3f} m;"
              f" speed error on free stretches {res['mean_free_speed_error_m_s']:.3f} m/s; time"
              f" to complete {res['mean_time_to_complete_s']:.1f} s", flush=True)
    return 0


def _robot_controller(args):
    """``(controller(obs, env) -> action, description)`` for --controller dsac|classical."""
    from .experiments.robot import PurePursuit, check_robot_policy, policy_controller
    from .export import load_any

    if args.controller == "classical":
        return PurePursuit(), "classical (pure pursuit + reactive avoidance)"
    if args.policy is None:
        raise ConfigError("--controller dsac needs a POLICY (a run directory, a"
                          " policy_*.msgpack or an exported .npz)")
    act = load_any(args.policy)
    check_robot_policy(act, args.policy, path=args.path)
    return policy_controller(act), str(args.policy)


def _bench(args) -> int:
    from .bench import bench_actor, bench_learner, format_result

    if args.bench == "actor":
        if args.obs_dim < 1 or args.act_dim < 1 or args.seconds <= 0:
            raise ConfigError("--obs-dim, --act-dim and --seconds must be positive")
        if args.env is not None:
            from .envs import make_env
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


def _suite(args) -> int:
    import json

    if args.suite == "tasks":
        from .envs.tasks import TASKS
        if args.json:
            print(json.dumps([t.to_dict() for t in TASKS.values()]))
            return 0
        for t in TASKS.values():
            obs = "x".join(map(str, t.obs_shape))
            extra = f"  {t.settings}" if t.settings else ""
            note = f"  ({t.note})" if t.note else ""
            print(f"{t.name:24s} {t.env_id:28s} obs {obs:9s} act {t.act_dim:2d}{extra}{note}")
        return 0
    if args.suite == "report":
        from .experiments.report import write_report
        if not args.directory.is_dir():
            raise ConfigError(f"{args.directory} is not a directory")
        for path in write_report(args.directory):
            print(path)
        return 0
    from .experiments.suite import plan, run_status, run_sweep
    import shlex
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be positive; got {args.jobs}")
    try:
        extra = shlex.split(args.train_args)
    except ValueError as exc:
        raise ConfigError(f"--train-args {args.train_args!r}: {exc}") from None
    runs = plan(args.experiment, args.tasks, args.algos, args.seeds, args.iterations,
                args.eval_every, extra)
    out = args.out or Path("runs") / f"suite-{args.experiment}"
    _check_sweep_commands(runs, out)
    if args.dry_run:
        for r in runs:
            print(f"{run_status(out / 'runs' / r.name, r.iterations):9s} {r.name}")
        return 0
    counts = run_sweep(runs, out, args.jobs, experiment=args.experiment)
    return 130 if counts["stopped"] else 1 if counts["failed"] else 0


def _check_sweep_commands(runs, out: Path) -> None:
    """Parse each run's ``dsact train`` command and build its config, as the run would, so
    that a bad ``--train-args`` fails now (also in a dry run), not in every run's log."""
    from .config import build_config

    parser = build_parser()
    for r in runs:
        argv = r.command(out)[3:]  # after "python -m dsact"
        try:
            settings = _train_settings(parser.parse_args(argv))
        except _UsageError as exc:
            raise ConfigError(f"run {r.name}: {exc}") from None
        try:
            build_config(**settings)
        except ConfigError as exc:
            raise ConfigError(f"run {r.name}: {exc}") from None


if __name__ == "__main__":
    sys.exit(main())
