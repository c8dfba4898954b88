"""What the two trainers share, in three parts by what each owns: the run's parts and its
loop here (the envs and the sampler, the evaluation log, the RNGs, stopping signals, and
:meth:`TrainerBase.run`, which hands each iteration to the side jobs of
:mod:`dsact.training.hooks`: evaluation and the log, progress, checkpoints, and any hook the
user adds); the run's state and its checkpoints (:mod:`dsact.training.state`); the run
directory's files (:mod:`dsact.training.files`). The loops themselves are
:mod:`dsact.training.offpolicy` and :mod:`dsact.training.onpolicy`; how a run starts is
:mod:`dsact.training.lifecycle`."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import jax
import numpy as np

from .. import compile_cache, registry
from ..runs import rundir, serialization
from ..config import Config, validate
from ..envs import env_spec, instance_wrappers, make_run_env
from ..errors import ConfigError, TrainingDivergedError, TrainingInterrupted
from ..evaluate import BiasEstimator, make_evaluator
from ..sampling.vector import VectorSampler
from .components import env_factories
from .evaluation import EvaluationLog
from .guard import ADVICE, DivergenceGuard
from .hooks import Checkpoints, Evaluate, Hook, Progress
from .files import RunFiles
from .session import Callback, Signals, progress_bar
from .state import RunState


def make_trainer(config: Config, run_dir: Path, env: gym.Env | None = None,
                 eval_env: gym.Env | None = None, mode: str = "new",
                 inputs: tuple[Path, ...] = ()) -> "TrainerBase":
    """The trainer the registry names for ``config.run.algo`` (off- or on-policy), built
    with these arguments (see :class:`TrainerBase`)."""
    cls = registry.get(config.run.algo).trainer_class()
    return cls(config, run_dir, env, eval_env, mode, inputs)


class TrainerBase(RunState, RunFiles):
    """A training run of ``config`` (:func:`make_trainer` picks the subclass the registry
    names). ``env``/``eval_env``: optional gymnasium env instances (otherwise made from
    ``env_id``). ``run_dir``: where config.json, progress.csv, tb/, policies and the plot go;
    it is locked for the trainer's life (until :meth:`close`) and must be empty unless
    ``mode`` is ``"resume"`` (used by :meth:`resume`) or ``"overwrite"`` (its old run is
    removed first); see :mod:`dsact.runs.rundir`. ``inputs``: files the run starts from (a
    checkpoint, a model), which the run directory must not hold. Nothing is created before
    the env and config are validated."""

    on_policy = False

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
        if env is None:  # an instance (perhaps in IndexAction) is the user's, and trains
            probe.close()
        validate(config, env_spec=self.spec, env_instance=env is not None,
                 eval_env_instance=eval_env is not None)
        self.algo = registry.algorithm_for_run(config, self.spec)
        if rc.sampler != "local":
            from ..sampling.ray_samplers import AsyncRaySampler, RaySampler
            cls = AsyncRaySampler if rc.sampler == "ray-async" else RaySampler
            self.sampler = cls(config, self.spec)
        else:
            self.sampler = VectorSampler(env_fns, rc.seed, rc.env_id, rc.reward_scale,
                                         obs_shape=self.spec.obs_shape)
        if rc.evaluator == "ray":
            from ..sampling.ray_samplers import RayEvaluator
            evaluator = RayEvaluator(config, self.spec)
        else:
            evaluator = make_evaluator(rc, eval_fns)
        self.log = EvaluationLog(config, self.run_dir, evaluator)
        if rc.bias_every:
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

    def adopt(self, state, iteration: int, env_steps: int, random_warmup: bool = False) -> None:
        """Continue from trained parameters (a model file, :class:`~dsact.training.lifecycle.FromModel`):
        the state and the iteration and env-step counters carry on. ``random_warmup`` is for
        a loop with a warm-up (the off-policy one)."""
        self.state = state
        self.iteration = int(iteration)
        self.sampler.env_steps = int(env_steps)

    def warmup_steps_left(self) -> int:
        """Env steps of warm-up still to come before the first update; 0 for a loop without one."""
        return 0

    @staticmethod
    def check_env_step_budget(run, env_steps: int, random_warmup: bool) -> None:
        """Refuse an env-step budget this loop cannot keep, before the run exists (none here)."""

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
    def run(self, iterations: int, callback: Callback | None = None,
            hooks: Sequence[Hook] = ()) -> None:
        """Run until ``self.iteration == iterations`` (a total, not an increment);
        ``callback(info)`` after each iteration stops the run by returning ``False``.
        ``hooks``: more side jobs (:class:`~dsact.training.hooks.Hook`), called after the
        trainer's own (evaluation, progress, checkpoints) at each iteration and safe point."""
        hooks = list(hooks)
        for hook in hooks:
            if not isinstance(hook, Hook):
                raise ConfigError(f"hooks must be dsact.training.Hook objects; got {hook!r}")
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
                     Checkpoints(self.signals), *hooks]
            self._t0 = time.perf_counter() - self.wall_s  # earlier parts of the run included
            self._loop(iterations, callback, hooks)
            self.wall_s = time.perf_counter() - self._t0
            self.log.finished(self, wait=True)
            # Still under the signal handlers: a SIGTERM now (a sweep stopping) waits for the
            # run's last files instead of killing the process half-way through them.
            self.save_policy(self.run_dir / "policy_final.msgpack")
            self.plot()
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
















