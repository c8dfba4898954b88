"""``dsact suite``: the paper's experiments: the task table, sweeps, reports."""

from __future__ import annotations

from pathlib import Path

from ..config import ConfigError
from .common import HELP_FORMAT, Parser, UsageError


def add_parser(sub) -> None:
    s = sub.add_parser("suite", help="the paper's experiments: tasks, sweeps, reports")
    ssub = s.add_subparsers(dest="suite", parser_class=Parser, required=True)
    st = ssub.add_parser("tasks", help="list the task registry", formatter_class=HELP_FORMAT)
    st.add_argument("--json", action="store_true", help="print the tasks as one JSON list")
    sr = ssub.add_parser("run", help="run (or continue) an experiment's sweep", formatter_class=HELP_FORMAT)
    sr.add_argument("experiment", help="benchmark, bias, ablation-stability,"
                    " ablation-reward-scale, cost, mujoco-100k or discrete")
    sr.add_argument("--tasks", nargs="+", default=None, help="task names (default: the experiment's)")
    sr.add_argument("--algos", nargs="+", default=None, help="algo names (default: the experiment's)")
    sr.add_argument("--seeds", nargs="+", type=int, default=None,
                    help="default: the paper's 12345 22345 32345 42345 52345 (mujoco-100k: 1-5)")
    sr.add_argument("--iterations", type=int, default=None,
                    help="per run (default: 1,500,000; mujoco-100k: 100,000)")
    sr.add_argument("--eval-every", type=int, default=None,
                    help="default: iterations / 50, at most 2,500 (mujoco-100k: 5,000)")
    sr.add_argument("--jobs", type=int, default=1,
                    help="runs at a time (processes); with 2 or more, each is pinned to a core"
                         " of its own with one XLA thread")
    sr.add_argument("--out", type=Path, default=None, help="default: runs/suite-EXPERIMENT")
    sr.add_argument("--dry-run", action="store_true",
                    help="list the runs (status, env, budget, flags) and start none")
    sr.add_argument("--overwrite", action="store_true",
                    help="start again the runs whose directory holds a finished run without"
                         " a checkpoint (another --iterations, checkpoints deleted); refused"
                         " otherwise, as the sweep cannot rebuild what they hold")
    sr.add_argument("--train-args", default=None, metavar="'FLAGS'",
                    help="extra `dsact train` flags for every run, in one quoted string"
                         " (--train-args='--batch-size 64'); not those the sweep sets (--env,"
                         " --algo, --seed, --iterations, --eval-every, --out, --run-name,"
                         " --resume, --init-from, --overwrite)")
    sp = ssub.add_parser("report", help="tables and figures of a sweep directory", formatter_class=HELP_FORMAT)
    sp.add_argument("directory", type=Path, help="the sweep's directory (suite run --out)")


def run(args) -> int:
    import json

    if args.suite == "tasks":
        from ..config import task_overrides
        from ..envs.tasks import TASKS
        if args.json:
            print(json.dumps([{**t.to_dict(), "settings": task_overrides(t.env_id)}
                              for t in TASKS.values()]))
            return 0
        for t in TASKS.values():
            obs = "x".join(map(str, t.obs_shape))
            settings = task_overrides(t.env_id)
            extra = f"  {settings}" if settings else ""
            note = f"  ({t.note})" if t.note else ""
            print(f"{t.name:24s} {t.env_id:28s} obs {obs:9s} act {t.act_dim:2d}{extra}{note}")
        return 0
    if args.suite == "report":
        from ..experiments.report import write_report
        if not args.directory.is_dir():
            raise ConfigError(f"{args.directory} is not a directory")
        for path in write_report(args.directory):
            print(path)
        return 0
    from ..experiments.suite import core_slots, keeps, plan, run_status, run_sweep
    import os
    import shlex
    import sys
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be positive; got {args.jobs}")
    try:
        extra = shlex.split(args.train_args or "")
    except ValueError as exc:
        raise ConfigError(f"--train-args {args.train_args!r}: {exc}") from None
    _check_train_args(extra)
    runs = plan(args.experiment, args.tasks, args.algos, args.seeds, args.iterations,
                args.eval_every, extra)
    _check_train_args(extra, runs)
    out = args.out or Path("runs") / f"suite-{args.experiment}"
    _check_sweep_commands(runs, out)
    if args.jobs > 1 and core_slots(args.jobs) is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
        print(f"dsact: --jobs {args.jobs} is more than the {cores} cores this process may use:"
              " the runs are not pinned and share the cores (each with XLA's threads)",
              file=sys.stderr, flush=True)
    if args.dry_run:
        for r in runs:
            status = run_status(r.run_dir(out), r.iterations)
            if status == "partial":
                why = keeps(r.run_dir(out))
                status += (" (no checkpoint: starts again)" if why is None else
                           f" (no checkpoint; holds {why}: refused without --overwrite)")
            print(f"{status:9s} {r.name}: {r.env_id}, {r.algo}, seed {r.seed},"
                  f" {r.iterations:,} iterations; {' '.join(r.extra)}")
        return 0
    counts = run_sweep(runs, out, args.jobs, experiment=args.experiment,
                       overwrite=args.overwrite)
    return 130 if counts["stopped"] else 1 if counts["failed"] else 0


#: The ``dsact train`` settings a sweep gives each run itself, and what sets them instead.
SWEEP_OWNS = {
    "env_id": "--tasks", "algo": "--algos", "seed": "--seeds", "iterations": "--iterations",
    "eval_every": "--eval-every", "reward_scale": "the experiment (its reward scales)",
    "out": "suite run --out", "run_name": "the sweep (one directory per run)",
    "resume": "the sweep (it resumes unfinished runs itself)",
    "init_from": "the sweep (each run starts from scratch)",
    "overwrite": "suite run --overwrite (finished runs without a checkpoint start again)"}


def _given(argv: list[str]) -> dict:
    """The ``dsact train`` settings that ``argv`` sets (those left at None are not given)."""
    from . import train

    try:
        given = vars(train.standalone_parser().parse_args(argv))
    except UsageError as exc:
        raise ConfigError(f"--train-args: {exc}") from None
    return {k: v for k, v in given.items() if v not in (None, False)}


def _check_train_args(extra: list[str], runs=()) -> None:
    """Refuse ``--train-args`` flags the sweep sets for each run (given there they would give
    every run of the grid the same seed, or directory, or task) and, for each of ``runs``,
    the flags its experiment puts on its command (mujoco-100k's ``--protocol fast`` and
    ``--eval-episodes 10``): given twice, the later value would win
    and make another experiment under the same name. ``--checkpoint-every`` (when the run
    saves) stays the user's."""
    given = _given(extra)
    owned = [name for name in SWEEP_OWNS if name in given]
    if owned:
        name = owned[0]
        raise ConfigError(f"--train-args sets --{name.replace('_', '-')}, which the sweep sets"
                          f" for each run; use {SWEEP_OWNS[name]}")
    for r in runs[:1]:  # every run of a sweep carries the same flags
        own = r.extra[:len(r.extra) - len(extra)]
        for name in sorted(set(given) & set(_given(own)) - {"checkpoint_every"}):
            flag = "--" + name.replace("_", "-")
            raise ConfigError(
                f"--train-args sets {flag}, which the experiment sets for each run"
                f" ({' '.join(own)}); another value makes another experiment: run it with"
                f" `dsact train`, or as a sweep of its own with --out elsewhere")


def _check_sweep_commands(runs, out: Path) -> None:
    """Parse each run's ``dsact train`` command and build its config, as the run would, so
    that a bad ``--train-args`` fails now (also in a dry run), not in every run's log."""
    from ..config import build_config
    from . import train

    parser = train.standalone_parser()
    for r in runs:
        argv = r.command(out)[4:]  # after "python -m dsact train"
        try:
            settings = train.settings(parser.parse_args(argv))
        except UsageError as exc:
            raise ConfigError(f"run {r.name}: {exc}") from None
        try:
            build_config(**settings)
        except ConfigError as exc:
            raise ConfigError(f"run {r.name}: {exc}") from None
