"""How a run begins: the one place that builds a trainer, for each of the four ways a run can
start. The API (:class:`dsact.DSACT`), the command line (through the API), the suite and the
benchmarks all start their runs here.

========================  ==================================================================
``start_run(config, d)``  a **new** run in run directory ``d``
``origin=FromModel(..)``  a new run continuing a saved model's parameters and counters
                          (``DSACT.load`` of a model file; no replay buffer: the loaded policy
                          refills a minibatch unless ``random_warmup``)
``origin=Fork(..)``       a new run from another run's checkpoint: buffer, random streams and
                          counters carry on; the evaluation log and the wall clock are its own
``resume_run(d)``         the **same** run, from the newest complete checkpoint in ``d``
========================  ==================================================================

Whether the algorithm is off- or on-policy is the trainer's business
(:func:`dsact.training.make_trainer` picks the class the registry names); nothing here asks.
Each start names one config and one run directory, so a run that holds a stack of seeds
(stacked train states, one directory per seed) is a list of these starts, not a second
lifecycle.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym

from ..runs import serialization
from ..config import Config, config_from_dict, validate
from ..errors import ConfigError
from .base import TrainerBase, make_trainer


@dataclass(frozen=True)
class New:
    """A run from freshly initialised networks."""


@dataclass(frozen=True)
class FromModel:
    """A run continuing a saved model (``DSACT.save``'s file, ``source``): its algorithm
    ``state`` and its ``iteration`` and ``env_steps`` counters (the policy-delay phase follows
    ``state.step``)."""
    state: Any
    iteration: int
    env_steps: int
    source: Path
    random_warmup: bool = False


@dataclass(frozen=True)
class Fork:
    """A run from another run's full-state checkpoint ``source`` (its ``arrays`` and ``meta``,
    as :func:`dsact.runs.serialization.load_arrays` read them)."""
    arrays: dict
    meta: dict
    source: Path


Origin = New | FromModel | Fork
NEW = New()


def start_run(config: Config, run_dir: Path, origin: Origin = NEW, *,
              env: gym.Env | None = None, eval_env: gym.Env | None = None,
              overwrite: bool = False) -> TrainerBase:
    """The trainer of a new run of ``config`` in ``run_dir`` (claimed for the trainer's
    life; ``overwrite`` removes the run it holds first), starting as ``origin`` says. A
    source file of the origin may not lie in ``run_dir``. A start that fails leaves nothing
    behind: the same call can run again."""
    inputs = () if isinstance(origin, New) else (Path(origin.source),)
    trainer = make_trainer(config, Path(run_dir), env, eval_env,
                           mode="overwrite" if overwrite else "new", inputs=inputs)
    try:
        if isinstance(origin, FromModel):
            trainer.adopt(origin.state, origin.iteration, origin.env_steps, origin.random_warmup)
        elif isinstance(origin, Fork):
            trainer.load_state_dict(origin.arrays, origin.meta, str(origin.source), fork=True)
    except BaseException:
        trainer._discard_run()
        trainer.close()
        raise
    return trainer


def resume_run(run_dir: Path, iterations: int | None = None) -> TrainerBase:
    """The trainer of the run in ``run_dir`` (off- or on-policy, as its config.json says),
    restored from its newest complete checkpoint: one that does not read back whole (a
    truncated write) is set aside as ``*.damaged`` and the next newest is used, with a line
    on stderr. ``iterations``: a new total for the run (not fewer than the checkpoint's).
    The checkpoint is read, and every refusal made, before anything in ``run_dir``
    changes."""
    from ..runs.checkpoint import list_checkpoints, newest_intact_checkpoint, set_damaged_aside

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"{run_dir} is not a run directory (it has no config.json)")
    if not list_checkpoints(run_dir):
        raise ConfigError(f"{run_dir} has no checkpoint to resume from (a run writes one"
                          " every --checkpoint-every iterations and at its end); start it"
                          " again with --overwrite")
    written = (run_dir / "config.json").read_bytes()
    try:
        data = json.loads(written)
    except ValueError as exc:
        raise ConfigError(f"{run_dir / 'config.json'}: not valid JSON ({exc})") from None
    config = config_from_dict(data)
    path, arrays, meta, damaged = newest_intact_checkpoint(run_dir)
    if iterations is not None:
        done = int(meta.get("iteration", 0))
        if iterations < done:
            raise ConfigError(
                f"{run_dir} is at iteration {done} (checkpoint {path.name});"
                f" --iterations is the run's total and cannot be {iterations}: give"
                f" {done} or more")
        config = validate(replace(config, run=replace(config.run, iterations=iterations)))
    trainer = make_trainer(config, run_dir, mode="resume")
    try:
        trainer.load_state_dict(arrays, meta, where=str(path))
    except BaseException:
        serialization.atomic_write_bytes(run_dir / "config.json", written)  # as it was
        trainer.close()
        raise
    set_damaged_aside(damaged, path)
    trainer.resumed_from = path
    return trainer
