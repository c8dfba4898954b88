"""The training loop's side jobs, each a small object: the loops call them in turn and know
nothing of what they do (SB3's callbacks, Brax's ``progress_fn``).

A hook has two calls, both optional:

* ``after_iteration(run, info)`` after every iteration; it may add to ``info``, the dict
  the user's callback receives (``iteration``, ``env_steps``, an evaluation's row, ...);
* ``safe_point(run, info, due)`` where the loop may stop and a checkpoint continues the run
  exactly (every iteration off-policy, the end of each batch on-policy); ``due``: the loop's
  checkpoint schedule says to write one here.

``run`` is the trainer; each hook says what it reads of it. A hook stops the run by raising
(:class:`~dsact.errors.TrainingDivergedError`, :class:`~dsact.errors.TrainingInterrupted`);
the user's callback stops it by returning ``False``.
"""

from __future__ import annotations

from ..errors import TrainingInterrupted
from .evaluation import EvaluationLog
from .guard import DivergenceGuard
from .session import Signals


class Hook:
    """A side job of the loop; both calls do nothing unless overridden."""

    def after_iteration(self, run, info: dict) -> None:
        pass

    def safe_point(self, run, info: dict, due: bool) -> None:
        pass


class Evaluate(Hook):
    """Evaluation and the log, every ``eval_every`` iterations and at the run's last
    (``total``): the guard checks the state and the update metrics since the last row
    (their means are the row's training columns), then :class:`EvaluationLog` evaluates and
    writes the row. Rows of the Ray evaluator's earlier evaluations are logged when they are
    back. Reads ``run.iteration``, ``run.state``, ``run.pending_metrics`` (emptied) and what
    :meth:`EvaluationLog.evaluate` reads."""

    def __init__(self, log: EvaluationLog, guard: DivergenceGuard, total: int):
        self.log, self.guard, self.total = log, guard, total

    def after_iteration(self, run, info: dict) -> None:
        if self.log.due(run.iteration, self.total):
            metrics = self.guard.check(run.state, run.pending_metrics, run.iteration)
            run.pending_metrics = []
            row = self.log.evaluate(run, metrics)
            if row is not None:
                info.update(row)
        rows = self.log.finished(run)
        if rows:  # an earlier iteration's evaluation, back from the Ray evaluator
            info.update({k: v for k, v in rows[-1].items() if k not in info},
                        eval_iteration=rows[-1]["iteration"])


class Progress(Hook):
    """The progress bar (plain lines when stderr is not a terminal): one tick per iteration,
    the newest evaluation's return beside it. Reads only ``info``."""

    def __init__(self, bar):
        self.bar = bar

    def after_iteration(self, run, info: dict) -> None:
        self.bar.update(1)
        if "eval_return_mean" in info:
            self.bar.set_postfix(eval_return=f"{info['eval_return_mean']:.1f}")


class Checkpoints(Hook):
    """At a safe point: a full-state checkpoint when one is ``due`` or a stopping signal
    arrived (then the run stops with :class:`TrainingInterrupted`); the checkpoint's figures
    go into ``info``. A checkpoint only the signal asked for keeps the episodes under way
    (the run that never stopped does not restart them there). Reads ``run.checkpoint()`` and
    ``run.buffered_in_checkpoint()``."""

    def __init__(self, signals: Signals):
        self.signals = signals

    def safe_point(self, run, info: dict, due: bool) -> None:
        if not (due or self.signals.received is not None):
            return
        path, size, secs = run.checkpoint(keep_episodes=not due)
        info["checkpoint"] = {"path": str(path), "bytes": size, "seconds": secs,
                              "buffer_transitions": run.buffered_in_checkpoint()}
        if self.signals.received is not None:
            raise TrainingInterrupted(self.signals.received, path)
