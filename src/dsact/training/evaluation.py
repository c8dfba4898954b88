"""Evaluation and logging, one job: when an evaluation is due, play the current policy, add
the value-bias estimate when due, write the row (progress.csv, TensorBoard), keep the best
policy. With ``--evaluator ray`` the episodes run on a Ray actor while training goes on, and
their rows are logged when they are back; the loop does not know which evaluator it has."""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import numpy as np

from ..evaluate import Evaluator
from ..runs.logger import RunLogger
from .session import say


class EvaluationLog:
    """The run's evaluations and its log. What it reads of the trainer when it evaluates:
    ``iteration``, ``env_steps``, ``wall_s``, ``state`` (the actor; the whole state for the
    bias probe), ``act_key``, ``act_deterministic``, ``sampler.pop_episode_returns()``,
    ``sampler.pop_row_metrics()`` and ``save_policy``. Its ``history``, ``best_return`` and
    ``eval_s`` are part of a checkpoint."""

    def __init__(self, config, run_dir: Path, evaluator, bias_estimator=None, bias_probe=None):
        self.config, self.run_dir = config, Path(run_dir)
        self.evaluator, self.bias_estimator, self._bias_probe = evaluator, bias_estimator, bias_probe
        self.history: list[dict[str, float]] = []
        self.best_return = -math.inf
        self.eval_s = 0.0  # part of the run's wall time spent in evaluation
        self._logger: RunLogger | None = None
        self._limit_told = False

    @property
    def remote(self) -> bool:
        """Evaluations run on the Ray evaluator (their rows are logged when they are back)."""
        return self.evaluator is not None and not isinstance(self.evaluator, Evaluator)

    def open(self, metric_names: list[str]) -> None:
        """Open progress.csv and TensorBoard with these training columns; a resumed run
        writes the rows up to its checkpoint again, exactly."""
        if self._logger is None:
            rc = self.config.run
            bias = (["value_bias"] + (["value_bias_truncated"] if rc.bias_tail == "rollout" else [])
                    if rc.bias_every else [])
            names = metric_names + bias
            self._logger = RunLogger(self.run_dir, names, self.config.run.tensorboard)
            for row in self.history:
                self._logger.write_csv(row)

    def due(self, iteration: int, total: int) -> bool:
        return iteration % self.config.run.eval_every == 0 or iteration == total

    def evaluate(self, trainer, metrics: dict[str, float]) -> dict[str, float] | None:
        """Evaluate the trainer's current policy; ``metrics``: the training columns of the
        row. Returns the row logged now (None when the Ray evaluator will bring it later)."""
        actor = trainer.algo.policy_actor(trainer.state)
        head = {"iteration": trainer.iteration, "env_steps": trainer.env_steps,
                "wall_s": round(trainer.wall_s, 3), "eval_s": round(self.eval_s, 3)}
        t_eval = time.perf_counter()
        if self.remote:
            actor = jax.device_get(actor)  # the snapshot this evaluation is of
            payload = {"head": head, "actor": actor}  # its "tail" follows below
            self.evaluator.submit(actor, trainer.iteration, payload)
        else:
            act = trainer.act_deterministic
            returns = self.evaluator.run(lambda obs: act(actor, obs, trainer.act_key, 0),
                                         index=trainer.iteration)
        bias = {}
        if self.bias_estimator is not None and trainer.iteration % self.config.run.bias_every == 0:
            bias = self.bias_estimator.run(
                self._bias_probe, jax.random.fold_in(trainer.act_key, trainer.iteration),
                trainer.state)
        self.eval_s += time.perf_counter() - t_eval
        train_returns = trainer.sampler.pop_episode_returns()
        tail = {"train_return_mean": float(np.mean(train_returns)) if train_returns else math.nan,
                **bias, **metrics, **trainer.sampler.pop_row_metrics()}
        if self.remote:
            payload["tail"] = tail
            return None
        return self._log(trainer, head, tail, returns, self.evaluator.cut_episodes,
                         self.evaluator.max_steps, actor)

    def finished(self, trainer, wait: bool = False) -> list[dict[str, float]]:
        """Log the rows of the Ray evaluator's finished evaluations, oldest first (with
        ``wait``: all of them, waiting for those still running)."""
        if not self.remote or not len(self.evaluator):
            return []
        return [self._log(trainer, p["head"], p["tail"], returns, cut, limit, p["actor"])
                for p, returns, cut, limit in self.evaluator.finished(wait)]

    def _log(self, trainer, head, tail, returns, cut, limit, actor) -> dict[str, float]:
        self._tell_limit(head["iteration"], cut, limit)
        row = {**head,
               "eval_return_mean": float(np.mean(returns)), "eval_return_std": float(np.std(returns)),
               "eval_return_min": float(np.min(returns)), "eval_return_max": float(np.max(returns)),
               **tail}
        self.history.append(row)
        self._logger.log(row)
        if row["eval_return_mean"] > self.best_return:
            self.best_return = row["eval_return_mean"]
            trainer.save_policy(self.run_dir / "policy_best.msgpack", actor,
                                head["iteration"], head["env_steps"])
        return row

    def _tell_limit(self, iteration: int, cut: int, limit: int) -> None:
        """Say (once per run) that evaluation episodes were cut at the step limit."""
        if cut and not self._limit_told:
            self._limit_told = True
            why = ("set by --eval-max-steps" if self.config.run.eval_max_steps else
                   "the env has no time limit of its own")
            say(f"dsact: note: {cut} evaluation episode(s) at iteration {iteration} reached"
                f" the evaluation step limit ({limit} steps; {why}) without ending. Their"
                f" returns are those of the first {limit} steps; change the limit with"
                " --eval-max-steps.")

    def state_dict(self) -> dict:
        return {"eval_s": self.eval_s, "history": self.history,
                "best_return": self.best_return if np.isfinite(self.best_return) else None}

    def load_state_dict(self, meta: dict) -> None:
        self.eval_s = float(meta.get("eval_s", 0.0))
        self.best_return = -np.inf if meta["best_return"] is None else float(meta["best_return"])
        self.history = list(meta["history"])

    def close_log(self) -> None:
        if self._logger is not None:
            self._logger.close()
            self._logger = None

    def close(self) -> None:
        self.close_log()
        for part in (self.evaluator, self.bias_estimator):
            if part is not None:
                part.close()
