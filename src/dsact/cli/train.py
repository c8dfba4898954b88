"""``dsact train``: every config field a flag (its docstring the help, grouped by the
algorithms that read it), a run directory, progress; ``--resume`` continues a run and
``--init-from`` starts a new one from its checkpoint."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from .. import registry
from ..config import (OFF_POLICY_GROUPS, ON_POLICY_GROUPS, PROTOCOL_PRESETS, RUN_GROUPS,
                      ConfigError, RunConfig, algo_config_classes, field_docs, field_kinds)
from ..runs.migrate import OLD_ALPHA_SWITCH
from .common import Parser


#: ``DSACT.load``'s refusals in the command line's words.
CLI_WORDS = {
    "not_a_model": "--init-from takes a run's checkpoint (RUN/checkpoints/ckpt_*.msgpack) or a"
                   " model file (DSACT.save); a policy file holds the actor alone, without the"
                   " critics and optimisers a run continues from",
    "env": "--env",
    "wrapped": "continue it from Python with DSACT.load(FILE, env=the same wrapped env)"}


def add_parser(sub) -> None:
    _add_train_flags(sub.add_parser("train", help="train an agent and write a run directory"))


def standalone_parser() -> Parser:
    """The ``train`` subcommand's parser alone (``dsact suite run`` checks each run's flags)."""
    p = Parser(prog="dsact train")
    _add_train_flags(p)
    return p


def _add_train_flags(t) -> None:
    _add_config_flags(t)
    t.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue RUN_DIR from its newest complete checkpoint (with --iterations:"
                        " the new total)")
    t.add_argument("--init-from", type=Path, default=None, metavar="FILE",
                   help="start a new run from another run's checkpoint (RUN/checkpoints/"
                        "ckpt_*.msgpack: networks, optimisers, temperature, replay buffer,"
                        " counters) or a saved model, under the saved run's settings with the"
                        " flags given here changed (e.g. --env with the same spaces,"
                        " --risk-lambda); --iterations counts the iterations of this run")
    t.add_argument("--overwrite", action="store_true",
                   help="replace the run the directory holds (only a run's own files are"
                        " removed; a folder holding others is refused)")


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
    """(title, fields, class each is taken from): the run's groups (dsact.config.RUN_GROUPS),
    then algorithm settings by the set of algorithms that read them."""
    readers = {**dict.fromkeys(OFF_POLICY_GROUPS, ", ".join(registry.names(on_policy=False))),
               **dict.fromkeys(ON_POLICY_GROUPS, ", ".join(registry.names(on_policy=True)))}
    groups = []
    for group in RUN_GROUPS:
        flds = [f for f in dataclasses.fields(group) if f.name not in ("progress", "tensorboard")]
        what = group.__doc__.rstrip(".")  # one sentence
        what = what[0].lower() + what[1:]
        kind = ("off-policy " if group in OFF_POLICY_GROUPS else
                "on-policy " if group in ON_POLICY_GROUPS else "")
        title = f"{kind}run: {what} ({readers.get(group, 'every algorithm')})"
        groups.append((title, flds, RunConfig))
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
        docs, kinds = field_docs(cls), field_kinds(cls)
        for f in flds:
            names = [f"--{f.name.replace('_', '-')}"] + (["--env"] if f.name == "env_id" else [])
            kind = kinds[f.name][0]
            default = f.default if f.default is not dataclasses.MISSING else None
            doc = _algo_help() if f.name == "algo" else docs.get(f.name, "")
            help_ = (doc if default is None and "default:" in doc else  # the doc says it
                     f"{doc} (default: {default}{_preset_defaults(f.name, default)})".strip())
            kw = dict(dest=f.name, default=argparse.SUPPRESS, help=help_.replace("%", "%%"))
            if kind is bool:
                group.add_argument(*names, action=argparse.BooleanOptionalAction, **kw)
            elif kind is tuple:
                group.add_argument(*names, type=int, nargs="+", metavar="N", **kw)
            else:
                group.add_argument(*names, type=kind, **kw)
    # the boolean flags that init_alpha_scaling replaced, in the meaning they had
    for on in (True, False):
        p.add_argument(f"--{'' if on else 'no-'}alpha-follows-reward-scale",
                       dest="init_alpha_scaling", action="store_const",
                       const=OLD_ALPHA_SWITCH[on], default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")


def settings(args) -> dict:
    """The ``train`` flags given, as :func:`dsact.config.build_config` settings."""
    settings = {k: v for k, v in vars(args).items()
                if k not in ("command", "no_progress", "no_tensorboard", "resume", "overwrite",
                             "init_from")}
    settings["progress"] = not args.no_progress
    settings["tensorboard"] = not args.no_tensorboard
    return settings


def run(args) -> int:
    from ..api import DSACT

    if args.resume is not None:
        return _resume(args)
    settings_ = settings(args)
    if args.init_from is not None:
        model = DSACT._load(args.init_from, settings_.pop("env_id", None), CLI_WORDS,
                            overwrite=args.overwrite, **settings_)
    else:
        model = DSACT(settings_.pop("env_id", RunConfig.env_id), overwrite=args.overwrite,
                      **settings_)
    model.setup()  # validates the env and claims the run directory before the banner
    rc = model.config.run
    if args.init_from is not None:
        protocol = (f"from {args.init_from} at iteration {model.iteration}, env step"
                    f" {model.num_timesteps}; warm-up {model.warmup_steps_left}")
    elif registry.get(rc.algo).on_policy:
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
    from ..errors import CheckpointWriteError, TrainingDivergedError, TrainingInterrupted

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
    from ..api import DSACT

    extra = sorted(k for k in vars(args) if k not in (
        "command", "no_progress", "no_tensorboard", "resume", "iterations", "overwrite",
        "init_from")) + (["overwrite"] if args.overwrite else []) + (
        ["init-from"] if args.init_from is not None else [])
    if extra:
        flags = {a.dest: a.option_strings[-1] for a in standalone_parser()._actions
                 if a.option_strings}
        named = [flags.get(k, k if k.startswith("-") else "--" + k.replace("_", "-"))
                 for k in extra]
        raise ConfigError(f"--resume takes only --iterations; the run's config.json fixes the rest"
                          f" (got {', '.join(named)})")
    t0 = time.perf_counter()
    model = DSACT.resume(args.resume, getattr(args, "iterations", None))
    total = model.config.run.iterations
    print(f"dsact: resuming {args.resume} from {model.resumed_from.name} (iteration"
          f" {model.iteration}) to {total} iterations; loaded in"
          f" {time.perf_counter() - t0:.2f} s", flush=True)
    more = total - model.iteration
    if more == 0:
        final = model.run_dir / "policy_final.msgpack"
        had_final = final.is_file()
        try:
            if not had_final:  # stopped exactly at its total: write what its end writes
                model._trainer.run(total)
        finally:
            model.close()
        wrote = "" if had_final else (f"; wrote {final.name} and the learning curve from"
                                      " its checkpoint")
        print(f"dsact: {args.resume} is already at {total} iterations; nothing to train{wrote}"
              " (give a larger --iterations to go on)", flush=True)
        return 0
    code = _guarded_run(lambda: model.learn(iterations=more, callback=_report), model.close,
                        args.resume)
    if code is not None:
        return code
    last = model.history[-1] if model.history else {}
    print(f"dsact: done; final eval return {last.get('eval_return_mean', float('nan')):.2f}", flush=True)
    return 0
