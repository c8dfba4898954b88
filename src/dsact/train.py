"""The off-policy trainer: warm-up, collect, update, evaluate, log. Nothing algorithmic.

One iteration = ``samples_per_iteration`` env steps (split over ``num_envs``) and
``updates_per_iteration`` jitted updates on minibatches from the replay buffer.

Overlap: each iteration first dispatches its update(s) -- JAX runs them asynchronously on
the device threads -- and then steps the envs with the policy parameters from *before* that
update, which are already available. This is the authors' order (an iteration's samples come
from the policy after the previous update); the only difference is that an update's
minibatch is drawn before the same iteration's new samples are added. It lets env stepping
and learning run at the same time and keeps everything deterministic.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from . import compile_cache, registry, rundir, serialization
from .algos import Batch
from .config import Config, ConfigError
from .envs import EnvSpec, env_spec, evaluation_copy, instance_wrappers, make_run_env
from .evaluate import BiasEstimator, Evaluator
from .logger import RunLogger, plot_learning_curve
from .replay import FrameReplayBuffer, ReplayBuffer, replay_memory_bytes
from .sampling import HostPolicy, NonFiniteActionError, UniformPolicy, VectorSampler


class TrainingDivergedError(RuntimeError):
    """Non-finite losses or parameters: training stopped, files already written are kept."""


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (disk full, permissions); the previous one is intact."""


class TrainingInterrupted(Exception):
    """SIGINT/SIGTERM arrived: a checkpoint was written and training stopped."""

    def __init__(self, signal_name: str, checkpoint: Path):
        super().__init__(f"{signal_name}: checkpoint written to {checkpoint}")
        self.signal_name, self.checkpoint = signal_name, checkpoint


Callback = Callable[[dict[str, Any]], Any]


def make_algorithm(cfg: Config, spec: EnvSpec):
    """The algorithm named by ``cfg.run.algo`` for an env of this spec."""
    obs = spec.obs_shape if len(spec.obs_shape) > 1 else spec.obs_dim  # images: the shape
    return registry.make_algorithm(cfg.run.algo, effective_algo_config(cfg), obs, spec.act_low,
                                   spec.act_high)


def effective_algo_config(cfg: Config):
    """``cfg.algo`` as the update uses it: the initial log(alpha) is ``init_log_alpha`` plus
    log(c) (``init_alpha_scaling`` follow), log(min(1, c)) (down, the default) or nothing
    (fixed), for the run's reward scale c. Rewards scaled by c scale Q by c, and alpha's own
    loss does not depend on c, so an entropy bonus that starts at alpha = 1 outweighs rewards
    of scale 0.01 for thousands of updates (docs/benchmarks: Pendulum-v1 and HalfCheetah-v5
    do not learn); starting at c keeps the scale-1 balance. At c = 10 starting at c learned
    worse than starting at 1 on both tasks, hence 'down'."""
    algo = cfg.algo
    scaling, c = getattr(algo, "init_alpha_scaling", "fixed"), cfg.run.reward_scale
    factor = {"follow": c, "down": min(1.0, c)}.get(scaling, 1.0)
    if factor != 1.0:
        algo = replace(algo, init_log_alpha=algo.init_log_alpha + math.log(factor))
    return algo


def make_trainer(config: Config, run_dir: Path, env: gym.Env | None = None,
                 eval_env: gym.Env | None = None, mode: str = "new") -> "Trainer":
    """The trainer the registry names for ``config.run.algo`` (off- or on-policy), built
    with these arguments (see :class:`Trainer`)."""
    cls = registry.get(config.run.algo).trainer_class()
    return cls(config, run_dir, env, eval_env, mode)


class Trainer:
    """Runs the off-policy protocol of ``config.run`` for the algorithm of ``config.algo``
    (:func:`make_trainer` picks this class or the on-policy one from the registry).

    ``env``/``eval_env``: optional gymnasium env instances (otherwise made from ``env_id``).
    ``run_dir``: where config.json, progress.csv, tb/, policies and the plot go; it is
    locked for the trainer's life (until :meth:`close`) and must be empty unless ``mode`` is
    ``"resume"`` (used by :meth:`resume`) or ``"overwrite"`` (its old content is removed
    first); see :mod:`dsact.rundir`. Nothing is created before the env and config are
    validated.

    What it calls on the algorithm is :class:`dsact.algos.protocol.OffPolicyLearner`.
    """

    uses_replay = True
    on_policy = False

    def __init__(self, config: Config, run_dir: Path, env: gym.Env | None = None,
                 eval_env: gym.Env | None = None, mode: str = "new"):
        spec = registry.get(config.run.algo)
        if spec.on_policy != self.on_policy:
            kind = "on-policy" if spec.on_policy else "off-policy"
            raise ConfigError(
                f"{spec.name} is {kind}; {type(self).__name__} cannot run it: build the trainer"
                " with dsact.train.make_trainer(config, run_dir), which picks the right one")
        compile_cache.enable()  # before anything compiles: later runs skip the compile time
        self.config = config
        self.run_dir = Path(run_dir)
        self._lock: rundir.RunDirLock | None = None
        self.sampler = self.evaluator = self.bias_estimator = None
        try:
            self._build(env, eval_env)
            self._lock = rundir.claim(self.run_dir, mode)
            serialization.atomic_write_bytes(self.run_dir / "config.json",
                                             (self.config.to_json() + "\n").encode())
        except BaseException:
            self.close()
            if self._lock is not None:
                self._lock.abandon()
            raise

    def _build(self, env, eval_env) -> None:
        config, rc = self.config, self.config.run
        env_fns, eval_fns = _env_factories(rc, env, eval_env)
        probe = env_fns[0]()
        self.spec = env_spec(rc.env_id, probe.observation_space, probe.action_space)
        if env is not None:  # recorded, so that dsact eval can say what it cannot rebuild
            self.spec = replace(self.spec, wrappers=instance_wrappers(env))
        probe_is_user_env = env is not None and probe is env
        if not probe_is_user_env:
            probe.close()
        self.algo = make_algorithm(config, self.spec)
        if rc.sampler == "ray":
            if env is not None:
                raise ConfigError("--sampler ray makes its envs from the env id on each Ray"
                                  " actor; it cannot use an env instance")
            from .ray_sampling import RaySampler
            self.sampler = RaySampler(config, self.spec)
        else:
            self.sampler = VectorSampler(env_fns, rc.seed, rc.env_id, rc.reward_scale,
                                         obs_shape=self.spec.obs_shape)
        if rc.evaluator == "ray":
            if env is not None or eval_env is not None:
                raise ConfigError("--evaluator ray makes its envs from the env id on a Ray actor;"
                                  " it cannot use an env instance")
            from .ray_sampling import RayEvaluator
            self.evaluator = RayEvaluator(config, self.spec)
        else:
            self.evaluator = make_evaluator(rc, eval_fns)
        if rc.bias_every:
            if env is not None:
                raise ConfigError("bias_every needs an env id, not an env instance")
            self.bias_estimator = BiasEstimator(
                [lambda: make_run_env(rc) for _ in range(rc.bias_episodes)],
                rc.bias_episodes,
                rc.seed + 2_000_003, rc.env_id, rc.reward_scale, config.algo.gamma)
        self.buffer = self._make_buffer()
        self.rng = np.random.default_rng(rc.seed)  # warm-up actions and minibatch indices
        self.act_rng = np.random.default_rng([rc.seed, 1])  # host-side exploration noise
        self._random_policy = UniformPolicy(np.array(self.spec.act_low),
                                            np.array(self.spec.act_high), self.rng)
        key = jax.random.PRNGKey(rc.seed)
        k_init, self.act_key = jax.random.split(key)
        self.state = self.algo.init(k_init)
        self._act = self.algo.make_act_fn(deterministic=False)
        # Host acting fetches the policy before each update, so the update may take over the
        # state's buffers (donate); the jitted act function would still need them.
        self._host_acting = rc.host_acting and not self.on_policy
        self._act_det = self.algo.make_act_fn(deterministic=True)
        self._bias_probe = self.algo.make_bias_probe() if rc.bias_every else None
        self.iteration = 0
        self.random_warmup = True  # False after adopt(): a trained policy collects instead
        self.act_calls = 0
        self.wall_s = 0.0
        self.eval_s = 0.0  # part of wall_s spent in evaluation
        self.best_return = -math.inf
        self.history: list[dict[str, float]] = []
        self._pending: list[dict] = []
        self._signal: str | None = None
        self.resumed_from: Path | None = None
        self._logger: RunLogger | None = None
        self._eval_limit_told = False

    def _make_buffer(self):
        """The replay buffer: frames stored once for images (:class:`FrameReplayBuffer`).
        Its full size is stated, and a buffer that would not fit in memory is refused now
        rather than after hours of training."""
        rc, spec = self.config.run, self.spec
        obs_dtype = np.dtype(spec.obs_dtype)
        image = len(spec.obs_shape) == 3
        fields = {
            "obs": (spec.obs_shape, obs_dtype), "action": ((spec.act_dim,), np.float32),
            "reward": ((), np.float32), "next_obs": (spec.obs_shape, obs_dtype),
            "terminated": ((), np.float32)}
        need = replay_memory_bytes(rc.buffer_size, spec.obs_shape, obs_dtype, spec.act_dim, image)
        have = available_memory_bytes()
        if have is not None and need > 0.9 * have:
            raise ConfigError(
                f"a full replay buffer of {rc.buffer_size:,} transitions needs"
                f" {need / 2**30:.1f} GiB; this machine has {have / 2**30:.1f} GiB available:"
                f" lower --buffer-size (at most about {int(0.9 * have / need * rc.buffer_size):,})")
        if image or need > 2**30:
            _say(f"dsact: the replay buffer will hold up to {need / 2**30:.2f} GiB"
                 f" ({rc.buffer_size:,} transitions"
                 + (", each frame stored once)" if image else ")")
                 + (f"; {have / 2**30:.1f} GiB available" if have is not None else ""))
        if image:
            return FrameReplayBuffer(rc.buffer_size, fields, stride=rc.num_envs)
        return ReplayBuffer(rc.buffer_size, fields)

    # --- acting -----------------------------------------------------------------------------
    def _policy(self, actor_params):
        """The exploration policy for one collection. With ``host_acting`` (default) the
        parameters come to the host once and every step's action is a numpy forward pass, so
        the envs step while the device computes the update just dispatched (a jitted act
        call would wait for that update on XLA's CPU backend); otherwise the jitted act
        function runs on the device, one call per step."""
        if self._host_acting:
            return HostPolicy(self.algo.host_act, jax.device_get(actor_params), self.act_rng,
                              self.spec.act_dim)

        def policy(obs):
            self.act_calls += 1
            return self._act(actor_params, obs, self.act_key, self.act_calls)
        return policy

    def predict(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self._act_det(self.state.actor, obs, self.act_key, 0))

    # --- the loop ---------------------------------------------------------------------------
    def adopt(self, state, iteration: int, env_steps: int, random_warmup: bool = False) -> None:
        """Continue from trained parameters (``DSACT.load``): the state, the iteration and
        env-step counters carry on, and the policy-delay phase follows ``state.step``. With no
        replay buffer to continue, the warm-up is skipped: the loaded policy collects the
        ``batch_size`` samples the first minibatch needs, unless ``random_warmup`` asks for
        the usual uniform-random warm-up of ``warmup`` samples."""
        self.state = state
        self.iteration = int(iteration)
        self.sampler.env_steps = int(env_steps)
        self.random_warmup = bool(random_warmup)

    def warmup_steps_left(self) -> int:
        """Env steps the warm-up still collects before the first update: ``warmup``
        uniform-random samples, raised to one minibatch (``batch_size``) when fewer, or after
        :meth:`adopt` one minibatch from the current policy; in whole steps of all
        ``num_envs`` envs; 0 once the buffer holds them."""
        held = self.buffer.total_added if self.random_warmup else len(self.buffer)
        return warmup_env_steps(self.config.run, self.random_warmup, held)

    def warmup(self) -> None:
        """Fill the buffer before the first update (:meth:`warmup_steps_left`), in chunks so
        that a stopping signal is honoured within a second or so."""
        rc = self.config.run
        policy = self._random_policy if self.random_warmup else self._policy(self.state.actor)
        steps = self.warmup_steps_left() // rc.num_envs
        while steps > 0:
            chunk = min(steps, _WARMUP_CHUNK)
            self.buffer.add(self._collect(chunk, policy))
            steps -= chunk
            if self._signal is not None:
                raise TrainingInterrupted(self._signal, self.checkpoint()[0])
        self.sampler.pop_episode_returns()

    def _collect(self, steps_per_env: int, policy) -> dict:
        try:
            return self.sampler.collect(steps_per_env, policy)
        except NonFiniteActionError as exc:
            self._diverged(f"the policy's actions became non-finite ({exc})")

    def run(self, iterations: int, callback: Callback | None = None) -> None:
        """Run until ``self.iteration == iterations`` (a total, not an increment);
        ``callback(info)`` after each iteration stops the run by returning ``False``."""
        self._check_iterations(iterations)
        # The handlers go in before the set-up: opening the log traces the update step
        # (seconds on a slow machine), and a signal then still gets its checkpoint.
        self._install_signals()
        bar = None
        try:
            bar, t0 = self._start_run(iterations)
            self._loop(iterations, callback, bar, t0)
            self.wall_s = time.perf_counter() - t0
            self._log_remote_evaluations(wait=True)
        except Exception as exc:
            if not isinstance(exc, TrainingInterrupted) and self._nothing_to_keep():
                self._discard_run()
            raise
        finally:
            if bar is not None:
                bar.close()
            self._restore_signals()
        self.save_policy(self.run_dir / "policy_final.msgpack")

    def _loop(self, iterations: int, callback: Callback | None, bar, t0: float) -> None:
        rc = self.config.run
        steps_per_env = rc.samples_per_iteration // rc.num_envs
        k = rc.updates_per_iteration
        # The phase of the policy-delay cycle is the number of updates the state has had.
        updates = int(jax.device_get(self.state.step))
        stop = False
        self.warmup()
        while self.iteration < iterations and not stop:
            # The policy that collects while this update runs: the one from before it.
            # With host acting its parameters are on the host before the update is
            # dispatched, so the update may take over the state's buffers (donate).
            policy = self._policy(self.state.actor)
            if k == 1:
                batch = Batch(**self.buffer.sample(self.rng, rc.batch_size))
            else:
                many = [self.buffer.sample(self.rng, rc.batch_size) for _ in range(k)]
                batch = Batch(**{f: np.stack([b[f] for b in many]) for f in many[0]})
            self.state, metrics = self._update(self.state, batch, updates)
            updates += k
            self._pending.append(metrics)
            self.buffer.add(self._collect(steps_per_env, policy))
            info = self._after_update(iterations, bar, t0)
            every = rc.checkpoint_every
            self._safe_point(info, t0, due=bool(every and self.iteration % every == 0)
                             or self.iteration == iterations)
            stop = _stop_requested(callback, info)

    def _nothing_to_keep(self) -> bool:
        """A new run that failed before its first evaluation, checkpoint or policy file (an
        env that returned NaN in the warm-up, say): what it wrote is only its start."""
        return (self._lock is not None and self._lock.fresh and not self.history
                and self._newest_checkpoint() is None
                and not any(self.run_dir.glob("policy_*.msgpack")))

    def _discard_run(self) -> None:
        """Remove what a failed start wrote (config.json, the log's header), as a start that
        fails before the directory is claimed leaves nothing: the same command can run again."""
        if self._logger is not None:
            self._logger.close()
            self._logger = None
        self._lock.discard()

    def _safe_point(self, info: dict, t0: float, due: bool) -> None:
        """Between iterations (both trainers): write a checkpoint when one is ``due`` or a
        stopping signal arrived (then stop with :class:`TrainingInterrupted`); the
        checkpoint's figures go into the callback's ``info``."""
        if not (due or self._signal is not None):
            return
        self.wall_s = time.perf_counter() - t0
        path, size, secs = self.checkpoint()
        held = self.config.run.checkpoint_buffer and self.uses_replay
        info["checkpoint"] = {"path": str(path), "bytes": size, "seconds": secs,
                              "buffer_transitions": len(self.buffer) if held else 0}
        if self._signal is not None:
            raise TrainingInterrupted(self._signal, path)

    def iterations_for_env_steps(self, env_steps: int) -> int:
        """How many more iterations collect at least ``env_steps`` more env steps, the
        warm-up still to come included (``DSACT.learn(total_timesteps)``); at least 1. A
        budget smaller than that warm-up is refused: it would silently collect several
        times what was asked for."""
        warm = self.warmup_steps_left()
        check_env_step_budget(self.config.run, env_steps, self.random_warmup, warm)
        return max(1, math.ceil((env_steps - warm) / self.config.run.samples_per_iteration))

    def _check_iterations(self, iterations: int) -> None:
        if iterations < 1:
            raise ConfigError(f"iterations must be a positive integer; got {iterations}")
        if iterations < self.iteration:
            raise ConfigError(f"the run is already at iteration {self.iteration}; iterations"
                              f" ({iterations}) is the run's total and cannot be smaller")

    def _start_run(self, iterations: int):
        """Log files and progress bar; returns (bar, t0) where t0 makes
        ``time.perf_counter() - t0`` the run's wall time, the time before a resume included."""
        rc = self.config.run
        self._open_logger()
        bar = _progress_bar(rc.progress, total=iterations, initial=self.iteration,
                            desc=f"{rc.algo} {rc.env_id}")
        return bar, time.perf_counter() - self.wall_s

    def _after_update(self, iterations: int, bar, t0: float) -> dict:
        """Count the iteration; evaluate and log when due. Returns the callback's info."""
        self.iteration += 1
        bar.update(1)
        info = {"iteration": self.iteration, "env_steps": self.env_steps}
        if self.iteration % self.config.run.eval_every == 0 or self.iteration == iterations:
            self.wall_s = time.perf_counter() - t0
            row = self._evaluate_and_log()
            if row is not None:
                info.update(row)
                bar.set_postfix(eval_return=f"{row['eval_return_mean']:.1f}")
        rows = self._log_remote_evaluations()
        if rows:  # an earlier iteration's evaluation, back from the Ray evaluator
            info.update({k: v for k, v in rows[-1].items() if k not in info},
                        eval_iteration=rows[-1]["iteration"])
            bar.set_postfix(eval_return=f"{rows[-1]['eval_return_mean']:.1f}")
        return info

    def _open_logger(self) -> None:
        if self._logger is None:
            names = self._metric_names() + (["value_bias"] if self.config.run.bias_every else [])
            self._logger = RunLogger(self.run_dir, names, self.config.run.tensorboard)
            for row in self.history:  # a resumed run: the rows up to its checkpoint, exactly
                self._logger.write_csv(row)

    def _install_signals(self) -> None:
        """SIGINT/SIGTERM ask for a checkpoint and a stop at the next safe point (within an
        iteration, or a warm-up chunk); a second one aborts at once (KeyboardInterrupt; the
        atomic writers leave no half-written file)."""
        import signal
        import threading

        self._signal, self._old_handlers = None, {}
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, frame):
            if self._signal is not None:
                self._restore_signals()
                raise KeyboardInterrupt(f"second {signal.Signals(signum).name}")
            self._signal = signal.Signals(signum).name
            print(f"dsact: {self._signal} received: writing a checkpoint and stopping"
                  " (send it again to abort at once)", file=sys.stderr, flush=True)

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, handler)

    def _restore_signals(self) -> None:
        import signal

        for sig, old in getattr(self, "_old_handlers", {}).items():
            signal.signal(sig, old)
        self._old_handlers = {}

    @property
    def env_steps(self) -> int:
        return self.sampler.env_steps

    def _metric_names(self) -> list[str]:
        """The update's metric names (the CSV's columns), from tracing the very call the
        loop makes first: same jitted function, phase, donation, argument shapes and dtypes.
        jit keeps that trace, so the first update does not trace the step again (tracing a
        whole DSAC-T step takes a second or more on a slow CPU: benchmarks/startup.py)."""
        rc = self.config.run
        k = rc.updates_per_iteration
        lead = (rc.batch_size,) if k == 1 else (k, rc.batch_size)
        batch = Batch(**{f: np.zeros((*lead, *shape), dtype)
                         for f, (shape, dtype) in self.buffer.spec.items()})
        phase = int(jax.device_get(self.state.step))
        update = lambda state, batch: self._update(state, batch, phase)  # noqa: E731
        return list(jax.eval_shape(update, self.state, batch)[1])

    def _update(self, state, batch: Batch, phase: int):
        """The loop's update: one step (``phase``: the updates ``state`` has had, known on
        the host) or, with ``updates_per_iteration`` k > 1, k steps in one call on ``batch``
        stacked k deep. The state is donated when the host acts (its policy is fetched)."""
        if self.config.run.updates_per_iteration == 1:
            return self.algo.step(state, batch, donate=self._host_acting, phase=phase)
        return self.algo.multi_step(state, batch, donate=self._host_acting)

    def _newest_checkpoint(self) -> Path | None:
        from .checkpoint import list_checkpoints
        kept = list_checkpoints(self.run_dir)
        return kept[-1] if kept else None

    def _diverged(self, what: str):
        """Stop with :class:`TrainingDivergedError` naming the iteration, the cause and the
        last checkpoint (all checkpoints are written from finite states)."""
        newest = self._newest_checkpoint()
        last = (f"the last good checkpoint is {newest}" if newest else
                "no checkpoint had been written yet")
        raise TrainingDivergedError(
            f"training diverged at iteration {self.iteration}: {what}; {last}, and the other"
            f" files written so far in {self.run_dir} are kept. Try a smaller learning rate or"
            " reward scale.")

    def _check_finite(self) -> dict[str, float]:
        """The divergence guard: the state (networks, targets, optimisers, alpha, b, omega)
        and the metrics the update uses must be finite. Diagnostics the update does not use
        (``algo.diagnostic_metrics``, e.g. DSAC's NLL) are logged but never stop a run.
        Returns the pending metrics' means (the row's training columns)."""
        metrics, bad = _mean_metrics(jax.device_get(self._pending))
        bad = [k for k in bad if k not in self.algo.diagnostic_metrics]
        if bad or not _all_finite(self.state):
            self._diverged(f"non-finite {', '.join(bad) or 'parameters'}")
        return metrics

    def _evaluate_and_log(self) -> dict[str, float] | None:
        """Evaluate the current policy and log its row. With ``--evaluator ray`` the episodes
        run on the Ray actor while training goes on; the row is logged by
        :meth:`_log_remote_evaluations` when they are back. Returns the row logged now, if any."""
        metrics = self._check_finite()
        self._pending = []
        actor = self.state.actor
        head = {"iteration": self.iteration, "env_steps": self.env_steps,
                "wall_s": round(self.wall_s, 3), "eval_s": round(self.eval_s, 3)}
        t_eval = time.perf_counter()
        remote = self._remote_evaluator
        if remote:
            actor = jax.device_get(actor)  # the snapshot this evaluation is of
            payload = {"head": head, "actor": actor}  # its "tail" follows below
            self.evaluator.submit(actor, self.iteration, payload)
        else:
            returns = self.evaluator.run(lambda obs: self._act_det(actor, obs, self.act_key, 0),
                                         index=self.iteration)
        bias = {}
        if self.bias_estimator is not None and self.iteration % self.config.run.bias_every == 0:
            bias["value_bias"] = self.bias_estimator.run(
                self._bias_probe, jax.random.fold_in(self.act_key, self.iteration), self.state)
        self.eval_s += time.perf_counter() - t_eval
        train_returns = self.sampler.pop_episode_returns()
        tail = {"train_return_mean": float(np.mean(train_returns)) if train_returns else math.nan,
                **bias, **metrics}
        if remote:
            payload["tail"] = tail
            return None
        return self._log_evaluation(head, tail, returns, self.evaluator.cut_episodes,
                                    self.evaluator.max_steps, actor)

    def _log_evaluation(self, head, tail, returns, cut, limit, actor) -> dict[str, float]:
        self._tell_eval_limit(head["iteration"], cut, limit)
        row = {**head,
               "eval_return_mean": float(np.mean(returns)), "eval_return_std": float(np.std(returns)),
               "eval_return_min": float(np.min(returns)), "eval_return_max": float(np.max(returns)),
               **tail}
        self.history.append(row)
        self._logger.log(row)
        if row["eval_return_mean"] > self.best_return:
            self.best_return = row["eval_return_mean"]
            self.save_policy(self.run_dir / "policy_best.msgpack", actor,
                             head["iteration"], head["env_steps"])
        return row

    @property
    def _remote_evaluator(self) -> bool:
        """Evaluations run on the Ray evaluator (their rows are logged when they are back)."""
        return self.evaluator is not None and not isinstance(self.evaluator, Evaluator)

    def _log_remote_evaluations(self, wait: bool = False) -> list[dict[str, float]]:
        """Log the rows of the Ray evaluator's finished evaluations, oldest first (with
        ``wait``: all of them, waiting for those still running)."""
        if not self._remote_evaluator or not len(self.evaluator):
            return []
        return [self._log_evaluation(p["head"], p["tail"], returns, cut, limit, p["actor"])
                for p, returns, cut, limit in self.evaluator.finished(wait)]

    def _tell_eval_limit(self, iteration: int, cut: int, limit: int) -> None:
        """Say (once per run) that evaluation episodes were cut at the step limit."""
        if cut and not self._eval_limit_told:
            self._eval_limit_told = True
            why = ("set by --eval-max-steps" if self.config.run.eval_max_steps else
                   "the env has no time limit of its own")
            _say(f"dsact: note: {cut} evaluation episode(s) at iteration {iteration} reached"
                 f" the evaluation step limit ({limit} steps; {why}) without ending. Their"
                 f" returns are those of the first {limit} steps; change the limit with"
                 " --eval-max-steps.")

    # --- the trainer's state -----------------------------------------------------------------
    def state_dict(self, include_buffer: bool | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """Everything needed to continue this run exactly, as ``(arrays, meta)``: named numpy
        arrays (the algorithm's state, the replay buffer unless ``include_buffer`` is False --
        default: the run's ``checkpoint_buffer`` -- and the metrics not yet logged) and
        JSON-able metadata (counters, RNG states, the evaluation history). A checkpoint file
        is exactly this (:mod:`dsact.checkpoint`)."""
        self._log_remote_evaluations(wait=True)  # the history is complete in a checkpoint
        if include_buffer is None:
            include_buffer = self.config.run.checkpoint_buffer
        include_buffer = bool(include_buffer and self.uses_replay)
        arrays = serialization.flatten_pytree(jax.device_get(self.state), "state/")
        if include_buffer:
            for k, v in self.buffer.state_dict().items():
                arrays[f"buffer/{k}"] = v
        pending = jax.device_get(self._pending)
        for k in (pending[0] if pending else {}):
            arrays[f"pending/{k}"] = np.array([np.asarray(p[k]) for p in pending])
        meta = {
            "config": self.config.to_dict(), "env": self.spec.to_dict(),
            "iteration": self.iteration, "act_calls": self.act_calls,
            "wall_s": self.wall_s, "eval_s": self.eval_s,
            "best_return": self.best_return if np.isfinite(self.best_return) else None,
            "history": self.history, "n_pending": len(pending),
            "buffer_included": include_buffer,
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "act_rng": json.dumps(self.act_rng.bit_generator.state),
            **self.sampler.state_dict(),
        }
        return arrays, meta

    def load_state_dict(self, arrays: dict[str, np.ndarray], meta: dict, where: str = "state") -> None:
        """Continue from :meth:`state_dict`'s output (this trainer built from the same
        config); the training episodes restart as after a checkpoint. ``where`` names the
        source in error messages."""
        self.state = jax.device_put(
            serialization.unflatten_like(self.state, arrays, "state/", where))
        if meta["buffer_included"]:
            self.buffer.load_state_dict(
                {k[len("buffer/"):]: v for k, v in arrays.items() if k.startswith("buffer/")})
        elif int(meta["iteration"]) > 0:
            self.random_warmup = False  # no buffer: the trained policy refills a minibatch
        n = int(meta["n_pending"])
        names = [k[len("pending/"):] for k in arrays if k.startswith("pending/")]
        self._pending = [{k: arrays[f"pending/{k}"][i] for k in names} for i in range(n)]
        self.iteration = int(meta["iteration"])
        self.sampler.load_state_dict(meta)
        self.act_calls = int(meta["act_calls"])
        self.wall_s = float(meta["wall_s"])
        self.eval_s = float(meta.get("eval_s", 0.0))
        self.best_return = -np.inf if meta["best_return"] is None else float(meta["best_return"])
        self.history = list(meta["history"])
        self.rng.bit_generator.state = json.loads(meta["numpy_rng"])
        if "act_rng" in meta:
            self.act_rng.bit_generator.state = json.loads(meta["act_rng"])
        self.restart_episodes()

    # --- checkpoints ------------------------------------------------------------------------
    def restart_episodes(self) -> None:
        self.sampler.restart(self.config.run.seed + 7919 * (self.iteration + 1))

    def checkpoint(self) -> tuple[Path, int, float]:
        """Write a full-state checkpoint, then restart the episodes; returns (path, bytes, s)."""
        from .checkpoint import save_checkpoint

        rc = self.config.run
        if not _all_finite(self.state):  # a checkpoint is always a state worth resuming
            self._diverged("non-finite parameters")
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

    @classmethod
    def resume(cls, run_dir: Path, iterations: int | None = None) -> "Trainer":
        """The trainer of ``run_dir``'s algorithm (off- or on-policy, whichever class this
        is called on), restored from the newest complete checkpoint in ``run_dir``."""
        from .checkpoint import list_checkpoints, load_checkpoint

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
        config = Config.from_dict(data)
        if iterations is not None:
            done = int(serialization.read_meta(ckpts[-1]).get("iteration", 0))
            if iterations < done:
                raise ConfigError(
                    f"{run_dir} is at iteration {done} (checkpoint {ckpts[-1].name});"
                    f" --iterations is the run's total and cannot be {iterations}: give"
                    f" {done} or more")
            config = replace(config, run=replace(config.run, iterations=iterations).validate())
        trainer = make_trainer(config, run_dir, mode="resume")
        load_checkpoint(trainer, ckpts[-1])
        trainer.resumed_from = ckpts[-1]
        return trainer

    # --- files ------------------------------------------------------------------------------
    def policy_meta(self) -> dict:
        return {"kind": "policy", "config": self.config.to_dict(), "env": self.spec.to_dict(),
                "iteration": self.iteration, "env_steps": self.env_steps}

    def save_policy(self, path: Path, actor=None, iteration: int | None = None,
                    env_steps: int | None = None) -> None:
        """The current policy, or ``actor`` (parameters of ``iteration``, ``env_steps``)."""
        from .policy import Policy
        meta = self.policy_meta()
        if actor is not None:
            meta.update(iteration=int(iteration), env_steps=int(env_steps))
        Policy(self.algo, self.state.actor if actor is None else actor, self.spec, meta).save(path)

    def plot(self) -> Path | None:
        """Draw learning_curve.png from progress.csv; returns its path."""
        if not self.history:
            return None
        return plot_learning_curve(self.run_dir, f"{self.config.run.algo} on {self.config.run.env_id}")

    def close(self) -> None:
        """Close the log files and the envs, and release the run directory's lock."""
        if getattr(self, "_logger", None) is not None:
            self._logger.close()
            self._logger = None
        if not getattr(self, "_closed", False):
            self._closed = True
            for part in (self.sampler, self.evaluator, self.bias_estimator):
                if part is not None:
                    part.close()
        if self._lock is not None:
            self._lock.release()


# --- helpers ------------------------------------------------------------------------------

def _env_factories(rc, env, eval_env):
    """Factories for the training envs and the evaluation envs."""
    if env is None:
        make_run_env(rc).close()  # fail early, with a clear message, on an unknown id
        return ([lambda: make_run_env(rc) for _ in range(rc.num_envs)],
                [lambda: make_run_env(rc) for _ in range(rc.eval_episodes)])
    if (rc.env_backend, rc.action_repeat, rc.end_without_reward, rc.frame_stack,
            rc.grayscale) != ("gymnasium", 1, 0, 1, False):
        raise ConfigError("env_backend, action_repeat, end_without_reward, frame_stack and"
                          " grayscale apply to env ids; an env instance is used as it is (wrap"
                          " it in dsact.envs.ActionRepeat, EndWithoutReward, StackFrames yourself)")
    if rc.num_envs != 1:
        raise ConfigError("num_envs > 1 needs an env id, not an env instance")
    if eval_env is not None:  # the user's eval env plays the K episodes in turn
        return [lambda: env], [lambda: eval_env]
    # the evaluator makes its envs while the trainer is built: a copy that cannot be made is
    # refused before the run directory is claimed
    return [lambda: env], [lambda: evaluation_copy(env) for _ in range(rc.eval_episodes)]


def warmup_env_steps(rc, random_warmup: bool = True, held: int = 0) -> int:
    """Env steps a warm-up collects before the first update when the buffer holds ``held``:
    ``warmup`` uniform-random samples raised to one minibatch (``batch_size``), or, without
    ``random_warmup`` (after ``DSACT.load``), one minibatch from the policy; in whole steps
    of all ``num_envs`` envs."""
    need = (max(rc.warmup, rc.batch_size) if random_warmup else rc.batch_size) - held
    return math.ceil(max(need, 0) / rc.num_envs) * rc.num_envs


def check_env_step_budget(rc, env_steps: int, random_warmup: bool = True,
                          warm: int | None = None) -> None:
    """Refuse a ``total_timesteps`` smaller than the warm-up still to come (``warm``, by
    default that of a new run): it would silently collect several times what was asked."""
    warm = warmup_env_steps(rc, random_warmup) if warm is None else warm
    if env_steps < warm:
        raise ConfigError(
            f"total_timesteps={env_steps:,} is less than the {warm:,} env steps of warm-up still"
            f" to come (warmup={rc.warmup:,}, protocol {rc.protocol}, batch_size {rc.batch_size})"
            f" before the first update; ask for at least {warm:,}, or set a smaller warmup= (at"
            f" least batch_size, {rc.batch_size})")


def make_evaluator(rc, env_fns) -> Evaluator:
    """The run's evaluator (also built by the Ray evaluator's actor: same start states)."""
    return Evaluator(env_fns, rc.eval_episodes, rc.seed + 1_000_003, rc.env_id,
                     max_steps=rc.eval_max_steps or None)


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux); None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _stop_requested(callback: Callback | None, info: dict) -> bool:
    """Call the user's callback; True when it asks to stop (returns ``False``)."""
    return callback is not None and callback(info) is False


def as_callback(callback) -> Callback | None:
    """``learn(callback=...)``'s argument as one callback: None, a function of ``info``, or
    a list of them (called in order, as SB3 takes a list; training stops when any returns
    ``False``). Anything else is a :class:`ConfigError`."""
    if callback is None or callable(callback):
        return callback
    if isinstance(callback, (list, tuple)) and all(callable(c) for c in callback):
        funcs = list(callback)

        def each(info):
            stops = [f(info) is False for f in funcs]
            return False if any(stops) else None
        return each
    raise ConfigError(f"callback must be a function of info or a list of them; got"
                      f" {type(callback).__name__}")


def _mean_metrics(pending: list[dict]) -> tuple[dict[str, float], list[str]]:
    """Mean of each metric over the iterations since the last log, and the names of the
    metrics that were non-finite. Actor metrics are NaN on iterations without an actor
    update (policy delay), so for them only the updated iterations count."""
    means, bad = {}, []
    for k in (pending[0] if pending else {}):
        vals = np.array([float(np.asarray(p[k])) for p in pending])
        if k in _ACTOR_METRICS:
            vals = vals[~np.isnan(vals)]
        if vals.size and not np.all(np.isfinite(vals)):
            bad.append(k)
        means[k] = float(np.mean(vals)) if vals.size else math.nan
    return means, bad


_ACTOR_METRICS = ("actor_loss", "entropy")


def _all_finite(tree) -> bool:
    leaves = [x for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return bool(jax.device_get(_finite(leaves)))


@jax.jit
def _finite(leaves):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


_WARMUP_CHUNK = 500  # env steps per env between two looks at the signal flag in the warm-up


def _say(line: str) -> None:
    """A line for the person at the terminal, above the progress bar if one is drawn."""
    from tqdm.auto import tqdm
    tqdm.write(line, file=sys.stderr)


def _progress_bar(enabled: bool, **kw):
    """A tqdm bar on a terminal; elsewhere (a redirected log) a plain line every
    :data:`PlainProgress.every_s` seconds, so logs get no carriage-return redraws."""
    from tqdm.auto import tqdm
    if enabled and not sys.stderr.isatty():
        return PlainProgress(**kw)
    return tqdm(disable=not enabled, dynamic_ncols=True, unit="it", **kw)


class PlainProgress:
    """The slice of tqdm's interface the trainers use, printing plain lines to stderr."""

    every_s = 30.0

    def __init__(self, total: int, initial: int = 0, desc: str = ""):
        self.total, self.n, self.desc = total, initial, desc
        self._start_n, self._t0 = initial, time.perf_counter()
        self._last, self._postfix = self._t0, ""

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self._last >= self.every_s:
            self._last = now
            rate = (self.n - self._start_n) / max(now - self._t0, 1e-9)
            print(f"{self.desc}: iteration {self.n}/{self.total} ({100 * self.n / self.total:.0f}%),"
                  f" {rate:.1f} it/s{self._postfix}", file=sys.stderr, flush=True)

    def set_postfix(self, **kw) -> None:
        self._postfix = "".join(f", {k.replace('_', ' ')} {v}" for k, v in kw.items())

    def close(self) -> None:
        pass
