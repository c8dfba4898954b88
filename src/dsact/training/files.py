"""The run directory's files, what a trainer writes beside its log: policy files, the
learning-curve plot, and the start it removes when a new run fails before it kept anything.
The directory is claimed (locked) for the trainer's life (:mod:`dsact.runs.rundir`); closing
releases it."""

from __future__ import annotations

from pathlib import Path

from ..runs.logger import plot_learning_curve


class RunFiles:
    """The files part of :class:`~dsact.training.base.TrainerBase`: it reads the trainer's
    ``run_dir``, ``_lock``, ``log``, ``sampler``, ``algo``, ``state`` and ``spec``."""

    def _nothing_to_keep(self) -> bool:
        """A new run that failed before its first evaluation, checkpoint or policy file (an
        env that returned NaN in the warm-up, say): what it wrote is only its start."""
        return (self._lock is not None and self._lock.fresh and not self.history
                and self._newest_checkpoint() is None
                and not any(self.run_dir.glob("policy_*.msgpack")))

    def _discard_run(self) -> None:
        """Remove what a failed start wrote (config.json, the log's header), as a start that
        fails before the directory is claimed leaves nothing: the same command can run again."""
        self.log.close_log()
        self._lock.discard()

    def policy_meta(self) -> dict:
        return {"kind": "policy", "config": self.config.to_dict(), "env": self.spec.to_dict(),
                "iteration": self.iteration, "env_steps": self.env_steps}

    def save_policy(self, path: Path, actor=None, iteration: int | None = None,
                    env_steps: int | None = None) -> None:
        """The current policy, or ``actor`` (parameters of ``iteration``, ``env_steps``)."""
        from ..policy.jax_policy import Policy
        meta = self.policy_meta()
        if actor is not None:
            meta.update(iteration=int(iteration), env_steps=int(env_steps))
        Policy(self.algo, self.algo.policy_actor(self.state) if actor is None else actor, self.spec, meta).save(path)

    def plot(self) -> Path | None:
        """Draw learning_curve.png from progress.csv; returns its path."""
        if not self.history:
            return None
        return plot_learning_curve(self.run_dir, f"{self.config.run.algo} on {self.config.run.env_id}")

    def close(self) -> None:
        """Close the log files and the envs, and release the run directory's lock."""
        if self.log is not None:
            self.log.close_log()
        if not getattr(self, "_closed", False):
            self._closed = True
            if self.sampler is not None:
                self.sampler.close()
            if self.log is not None:
                self.log.close()
        if self._lock is not None:
            self._lock.release()
