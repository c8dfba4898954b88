"""What the two trainers share: a run directory claimed for the run's life, the envs and the
sampler, the run's state (``state_dict`` / checkpoints / resume), stopping signals, and
:meth:`TrainerBase.run`, which hands each iteration to the side jobs of
:mod:`dsact.training.hooks` (evaluation and the log, progress, checkpoints). The loops
themselves are :mod:`dsact.training.offpolicy` and :mod:`dsact.training.onpolicy`."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np

from .. import compile_cache, registry, rundir, serialization
from ..config import Config, config_from_dict, validate
from ..envs import env_spec, instance_wrappers, make_run_env
from ..errors import (CheckpointWriteError, ConfigError, TrainingDivergedError,
                      TrainingInterrupted)
from ..evaluate import BiasEstimator, make_evaluator
from ..logger import plot_learning_curve
from ..sampling import VectorSampler
from .components import env_factories
from .evaluation import EvaluationLog
from .guard import ADVICE, DivergenceGuard
from .hooks import Checkpoints, Evaluate, Hook, Progress
from .session import Callback, Signals, progress_bar


def make_trainer(config: Config, run_dir: Path, env: gym.Env | None = None,
                 eval_env: gym.Env | None = None, mode: str = "new",
                 inputs: tuple[Path, ...] = ()) -> "TrainerBase":
    """The trainer the registry names for ``config.run.algo`` (off- or on-policy), built
    with these arguments (see :class:`TrainerBase`)."""
    cls = registry.get(config.run.algo).trainer_class()
    return cls(config, run_dir, env, eval_env, mode, inputs)


class TrainerBase:
    """A training run of ``config`` (:func:`make_trainer` picks the subclass the registry
    names). ``env``/``eval_env``: optional gymnasium env instances (otherwise made from
    ``env_id``). ``run_dir``: where config.json, progress.csv, tb/, policies and the plot go;
    it is locked for the trainer's life (until :meth:`close`) and must be empty unless
    ``mode`` is ``"resume"`` (used by :meth:`resume`) or ``"overwrite"`` (its old run is
    removed first); see :mod:`dsact.rundir`. ``inputs``: files the run starts from (a
    checkpoint, a model), which the run directory must not hold. Nothing is created before
    the env and config are validated."""

    on_policy = False
    #: Whether checkpoints can hold a replay buffer (the off-policy trainer's).
    holds_buffer = False

    def __init__(self, config: Config, run_dir: Path, env: gym.Env | None = None,
                 eval_env: gym.Env | None = None, mode: str = "new",
                 inputs: tuple[Path, ...] = ()):
        spec = registry.get(config.run.algo)
        if spec.on_policy != self.on_policy:
            kind = "on-policy" if spec.on_policy else "off-policy"
            raise ConfigError(
                f"{spec.name} is {kind}; {type(self).__name__} cannot run it: build the trainer"
                " with dsact.training.make_trainer(config, run_dir), which picks the right one")
        compile_cache.enable()  # before anything compiles: later runs skip the compile time
        self.config = config
        self.run_dir = Path(run_dir)
        self._lock: rundir.RunDirLock | None = None
        self.sampler = None
        self.log: EvaluationLog | None = None
        try:
            self._build(env, eval_env)
            self._lock = rundir.claim(self.run_dir, mode, inputs)
            serialization.atomic_write_bytes(self.run_dir / "config.json",
                                             (self.config.to_json() + "\n").encode())
        except BaseException:
            self.close()
            if self._lock is not None:
                self._lock.abandon()
            raise

    def _build(self, env, eval_env) -> None:
        config, rc = self.config, self.config.run
        env_fns, eval_fns = env_factories(rc, env, eval_env)
        probe = env_fns[0]()
        self.spec = env_spec(rc.env_id, probe.observation_space, probe.action_space)
        if env is not None:  # recorded, so that dsact eval can say what it cannot rebuild
            self.spec = replace(self.spec, wrappers=instance_wrappers(env))
        if not (env is not None and probe is env):
            probe.close()
        self.algo = registry.algorithm_for_run(config, self.spec)
        if rc.sampler != "local":
            if env is not None:
                raise ConfigError(f"--sampler {rc.sampler} makes its envs from the env id on each"
                                  " Ray actor; it cannot use an env instance")
            from ..ray_sampling import AsyncRaySampler, RaySampler
            cls = AsyncRaySampler if rc.sampler == "ray-async" else RaySampler
            self.sampler = cls(config, self.spec)
        else:
            self.sampler = VectorSampler(env_fns, rc.seed, rc.env_id, rc.reward_scale,
                                         obs_shape=self.spec.obs_shape)
        if rc.evaluator == "ray":
            if env is not None or eval_env is not None:
                raise ConfigError("--evaluator ray makes its envs from the env id on a Ray actor;"
                                  " it cannot use an env instance")
            from ..ray_sampling import RayEvaluator
            evaluator = RayEvaluator(config, self.spec)
        else:
            evaluator = make_evaluator(rc, eval_fns)
        self.log = EvaluationLog(config, self.run_dir, evaluator)
        if rc.bias_every:
            if env is not None:
                raise ConfigError("bias_every needs an env id, not an env instance")
            self.log.bias_estimator = BiasEstimator(
                [lambda: make_run_env(rc) for _ in range(rc.bias_episodes)],
                rc.bias_episodes,
                rc.seed + 2_000_003, rc.env_id, rc.reward_scale, config.algo.gamma,
                tail=rc.bias_tail)
            self.log._bias_probe = self.algo.make_bias_probe()
        self.rng = np.random.default_rng(rc.seed)  # warm-up actions and minibatch indices
        self._build_learner()
        key = jax.random.PRNGKey(rc.seed)
        k_init, self.act_key = jax.random.split(key)
        self.state = self.algo.init(k_init)
        self.act_deterministic = self.algo.make_act_fn(deterministic=True)
        self.iteration = 0
        self.act_calls = 0
        self.wall_s = 0.0
        #: the update metrics since the last logged row (its training columns are their means)
        self.pending_metrics: list[dict] = []
        self.guard = DivergenceGuard(self.run_dir, self.algo.diagnostic_metrics,
                                     self._newest_checkpoint)
        self.signals = Signals()
        self.resumed_from: Path | None = None

    def _build_learner(self) -> None:
        """What a loop adds to the shared parts (the replay buffer, acting); before the
        state exists."""

    # --- the parts, as a user reads them -----------------------------------------------------
    @property
    def env_steps(self) -> int:
        return self.sampler.env_steps

    @property
    def evaluator(self):
        return self.log.evaluator

    @property
    def history(self) -> list[dict[str, float]]:
        """The evaluation rows logged so far (as in progress.csv)."""
        return self.log.history

    def predict(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.act_deterministic(self.algo.policy_actor(self.state), obs, self.act_key, 0))

    # --- the run -----------------------------------------------------------------------------
    def run(self, iterations: int, callback: Callback | None = None) -> None:
        """Run until ``self.iteration == iterations`` (a total, not an increment);
        ``callback(info)`` after each iteration stops the run by returning ``False``."""
        self._check_iterations(iterations)
        # The handlers go in before the set-up: opening the log traces the update step
        # (seconds on a slow machine), and a signal then still gets its checkpoint.
        self.signals.install()
        bar = None
        try:
            self.log.open(self._metric_names())
            rc = self.config.run
            bar = progress_bar(rc.progress, total=iterations, initial=self.iteration,
                               desc=f"{rc.algo} {rc.env_id}")
            hooks = [Evaluate(self.log, self.guard, iterations), Progress(bar),
                     Checkpoints(self.signals)]
            self._t0 = time.perf_counter() - self.wall_s  # earlier parts of the run included
            self._loop(iterations, callback, hooks)
            self.wall_s = time.perf_counter() - self._t0
            self.log.finished(self, wait=True)
        except Exception as exc:
            if not isinstance(exc, TrainingInterrupted) and self._nothing_to_keep():
                self._discard_run()
                if isinstance(exc, TrainingDivergedError):  # its files are not kept: say so
                    raise TrainingDivergedError(
                        f"{exc.cause}; the run had no evaluation, checkpoint or policy yet, so"
                        f" {self.run_dir} was removed and the same command can run again."
                        f" {ADVICE}", cause=exc.cause) from None
            raise
        finally:
            if bar is not None:
                bar.close()
            self.signals.restore()
        self.save_policy(self.run_dir / "policy_final.msgpack")

    def _loop(self, iterations: int, callback: Callback | None, hooks: list[Hook]) -> None:
        """Iterate up to ``iterations``, calling :meth:`_after_iteration` after each iteration
        and :meth:`_safe_point` where a checkpoint continues the run exactly."""
        raise NotImplementedError

    def _metric_names(self) -> list[str]:
        raise NotImplementedError

    def _check_iterations(self, iterations: int) -> None:
        if iterations < 1:
            raise ConfigError(f"iterations must be a positive integer; got {iterations}")
        if iterations < self.iteration:
            raise ConfigError(f"the run is already at iteration {self.iteration}; iterations"
                              f" ({iterations}) is the run's total and cannot be smaller")

    def _after_iteration(self, hooks: list[Hook]) -> dict:
        """Count the iteration and run the hooks; returns the callback's ``info``."""
        self.iteration += 1
        self.wall_s = time.perf_counter() - self._t0
        info = {"iteration": self.iteration, "env_steps": self.env_steps}
        for hook in hooks:
            hook.after_iteration(self, info)
        return info

    def _safe_point(self, hooks: list[Hook], info: dict, due: bool) -> None:
        """Between iterations, where the run may stop: the hooks' ``safe_point`` (a
        checkpoint when ``due``); its figures go into the callback's ``info``."""
        self.wall_s = time.perf_counter() - self._t0
        for hook in hooks:
            hook.safe_point(self, info, due)

    def buffered_in_checkpoint(self) -> int:
        """Replay transitions a checkpoint of this run holds."""
        return 0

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

    # --- the run's state ------------------------------------------------------------------------
    def state_dict(self, include_buffer: bool | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """Everything needed to continue this run exactly, as ``(arrays, meta)``: named numpy
        arrays (the algorithm's state, the replay buffer unless ``include_buffer`` is False --
        default: the run's ``checkpoint_buffer`` -- and the metrics not yet logged) and
        JSON-able metadata (counters, RNG states, the evaluation history). A checkpoint file
        is exactly this (:mod:`dsact.checkpoint`)."""
        self.log.finished(self, wait=True)  # the history is complete in a checkpoint
        if include_buffer is None:
            include_buffer = self.config.run.checkpoint_buffer
        include_buffer = bool(include_buffer and self.holds_buffer)
        arrays = serialization.flatten_pytree(jax.device_get(self.state), "state/")
        if include_buffer:
            for k, v in self.buffer.state_dict().items():
                arrays[f"buffer/{k}"] = v
        pending = jax.device_get(self.pending_metrics)
        for k in (pending[0] if pending else {}):
            arrays[f"pending/{k}"] = np.array([np.asarray(p[k]) for p in pending])
        meta = {
            "config": self.config.to_dict(), "env": self.spec.to_dict(),
            "iteration": self.iteration, "act_calls": self.act_calls, "wall_s": self.wall_s,
            **self.log.state_dict(), "n_pending": len(pending),
            "buffer_included": include_buffer,
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            **self._rng_state(), **self.sampler.state_dict(),
        }
        return arrays, meta

    def _rng_state(self) -> dict:
        return {}

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict, where: str = "state",
                        fork: bool = False) -> None:
        """Continue from :meth:`state_dict`'s output (this trainer built from the same
        config); the training episodes restart as after a checkpoint. ``where`` names the
        source in error messages. ``fork``: this is a new run starting from another run's
        checkpoint (``DSACT.load`` of a checkpoint): everything carries on but the evaluation
        log and the wall clock, which are this run's own."""
        self.state = jax.device_put(
            serialization.unflatten_like(self.state, arrays, "state/", where))
        self._load_buffer(arrays, meta, where)
        n = int(meta["n_pending"])
        names = [k[len("pending/"):] for k in arrays if k.startswith("pending/")]
        self.pending_metrics = [{k: arrays[f"pending/{k}"][i] for k in names} for i in range(n)]
        self.iteration = int(meta["iteration"])
        self.sampler.load_state_dict(meta)
        self.act_calls = int(meta["act_calls"])
        if not fork:
            self.wall_s = float(meta["wall_s"])
            self.log.load_state_dict(meta)
        self.rng.bit_generator.state = json.loads(meta["numpy_rng"])
        self._load_rng_state(meta)
        self.restart_episodes()

    def _load_buffer(self, arrays, meta, where: str = "state") -> None:
        pass

    def _load_rng_state(self, meta) -> None:
        pass

    # --- checkpoints ----------------------------------------------------------------------------
    def restart_episodes(self) -> None:
        self.sampler.restart(self.config.run.seed + 7919 * (self.iteration + 1))

    def checkpoint(self) -> tuple[Path, int, float]:
        """Write a full-state checkpoint, then restart the episodes; returns (path, bytes, s)."""
        from ..checkpoint import save_checkpoint

        rc = self.config.run
        self.guard.require_finite(self.state, self.iteration)  # always a state worth resuming
        t = time.perf_counter()
        try:
            path, size = save_checkpoint(self, rc.keep_checkpoints)
        except OSError as exc:
            newest = self._newest_checkpoint()
            last = (f"the previous checkpoint {newest} is intact" if newest else
                    "no earlier checkpoint exists")
            raise CheckpointWriteError(
                f"could not write the checkpoint at iteration {self.iteration} in {self.run_dir}"
                f" ({exc.strerror or exc}); {last}. Free disk space (or use"
                " --no-checkpoint-buffer) and resume with `dsact train --resume`") from None
        self.restart_episodes()
        return path, size, time.perf_counter() - t

    def _newest_checkpoint(self) -> Path | None:
        from ..checkpoint import list_checkpoints
        kept = list_checkpoints(self.run_dir)
        return kept[-1] if kept else None

    @classmethod
    def resume(cls, run_dir: Path, iterations: int | None = None) -> "TrainerBase":
        """The trainer of ``run_dir``'s algorithm (off- or on-policy), restored from the
        newest complete checkpoint in ``run_dir``."""
        from ..checkpoint import list_checkpoints, load_checkpoint

        run_dir = Path(run_dir)
        ckpts = list_checkpoints(run_dir)
        if not (run_dir / "config.json").is_file():
            raise ConfigError(f"{run_dir} is not a run directory (it has no config.json)")
        if not ckpts:
            raise ConfigError(f"{run_dir} has no checkpoint to resume from (a run writes one"
                              " every --checkpoint-every iterations and at its end); start it"
                              " again with --overwrite")
        try:
            data = json.loads((run_dir / "config.json").read_text())
        except ValueError as exc:
            raise ConfigError(f"{run_dir / 'config.json'}: not valid JSON ({exc})") from None
        config = config_from_dict(data)
        if iterations is not None:
            done = int(serialization.read_meta(ckpts[-1]).get("iteration", 0))
            if iterations < done:
                raise ConfigError(
                    f"{run_dir} is at iteration {done} (checkpoint {ckpts[-1].name});"
                    f" --iterations is the run's total and cannot be {iterations}: give"
                    f" {done} or more")
            config = validate(replace(config, run=replace(config.run, iterations=iterations)))
        trainer = make_trainer(config, run_dir, mode="resume")
        load_checkpoint(trainer, ckpts[-1])
        trainer.resumed_from = ckpts[-1]
        return trainer

    # --- files ----------------------------------------------------------------------------------
    def policy_meta(self) -> dict:
        return {"kind": "policy", "config": self.config.to_dict(), "env": self.spec.to_dict(),
                "iteration": self.iteration, "env_steps": self.env_steps}

    def save_policy(self, path: Path, actor=None, iteration: int | None = None,
                    env_steps: int | None = None) -> None:
        """The current policy, or ``actor`` (parameters of ``iteration``, ``env_steps``)."""
        from ..policy import Policy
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
