"""The off-policy loop: warm-up, then collect, update, evaluate, log. Nothing algorithmic.

One iteration = ``samples_per_iteration`` env steps (split over ``num_envs``) and
``updates_per_iteration`` jitted updates on minibatches from the replay buffer.

Overlap: each iteration first dispatches its update(s) -- JAX runs them asynchronously on
the device threads -- and then steps the envs with the policy parameters from *before* that
update, which are already available. This is the authors' order (an iteration's samples come
from the policy after the previous update); the only difference is that an update's
minibatch is drawn before the same iteration's new samples are added. It lets env stepping
and learning run at the same time (1.15-1.25x a loop that waits for the update first,
docs/measurements.md) and keeps everything deterministic.

With ``--sampler ray-async`` the loop is the same list of steps without the lockstep: the
samplers step continuously (:class:`~dsact.sampling.ray_samplers.AsyncRaySampler`), each iteration
takes the chunks that are back, waiting only when the rate limiter says the next update would
run ahead of the data, and hands the samplers the actor from before its update.
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np

from ..algos import Batch
from ..errors import ConfigError, TrainingInterrupted
from ..sampling.vector import HostPolicy, NonFiniteActionError, UniformPolicy
from .base import TrainerBase
from .components import check_env_step_budget, make_replay_buffer, warmup_env_steps
from .hooks import Hook
from .session import Callback, stop_requested

_WARMUP_CHUNK = 500  # env steps per env between two looks at the signal flag in the warm-up


class Trainer(TrainerBase):
    """Runs the off-policy protocol of ``config.run`` for the algorithm of ``config.algo``.
    What it calls on the algorithm is :class:`dsact.algos.protocol.OffPolicyLearner`."""

    holds_buffer = True

    def _build_learner(self) -> None:
        rc = self.config.run
        self.buffer = make_replay_buffer(rc, self.spec)
        self.act_rng = np.random.default_rng([rc.seed, 1])  # host-side exploration noise
        self._random_policy = UniformPolicy(np.array(self.spec.act_low),
                                            np.array(self.spec.act_high), self.rng,
                                            discrete=self.spec.discrete)
        self._act = self.algo.make_act_fn(deterministic=False)
        # Host acting fetches the policy before each update, so the update may take over the
        # state's buffers (donate); the jitted act function would still need them.
        self._host_acting = rc.host_acting
        self.random_warmup = True  # False after adopt(): a trained policy collects instead

    # --- the loop --------------------------------------------------------------------------
    def _loop(self, iterations: int, callback: Callback | None, hooks: list[Hook]) -> None:
        rc = self.config.run
        steps_per_env = rc.samples_per_iteration // rc.num_envs
        k = rc.updates_per_iteration
        # The phase of the policy-delay cycle is the number of updates the state has had.
        updates = int(jax.device_get(self.state.step))
        stop = False
        self.warmup()
        if rc.sampler == "ray-async":
            return self._loop_async(iterations, callback, hooks, updates)
        while self.iteration < iterations and not stop:
            # The policy that collects while this update runs: the one from before it.
            # With host acting its parameters are on the host before the update is
            # dispatched, so the update may take over the state's buffers (donate).
            policy = self._policy(self.algo.policy_actor(self.state))
            self.state, metrics = self._update(self.state, self._minibatch(k), updates)
            updates += k
            self.pending_metrics.append(metrics)
            self.buffer.add(self._collect(steps_per_env, policy))
            stop = self._end_iteration(iterations, callback, hooks)

    def _loop_async(self, iterations: int, callback, hooks: list[Hook], updates: int) -> None:
        """The loop with asynchronous samplers: an iteration is the same k updates, on the
        transitions that are back; the limiter decides when it may start."""
        k, sampler = self.config.run.updates_per_iteration, self.sampler
        limiter = sampler.limiter
        stop = False
        while self.iteration < iterations and not stop:
            version = updates  # the actor the samplers get now: the one before this update
            actor = lambda: jax.device_get(self.algo.policy_actor(self.state))  # noqa: E731
            chunks = self._collect_async(
                lambda: sampler.exchange(version, actor, until=lambda: limiter.can_update(k)))
            for chunk in chunks:
                self.buffer.add(chunk)
            self.state, metrics = self._update(self.state, self._minibatch(k), updates)
            updates += k
            limiter.updated(k)
            self.pending_metrics.append(metrics)
            stop = self._end_iteration(iterations, callback, hooks)

    def _end_iteration(self, iterations: int, callback, hooks: list[Hook]) -> bool:
        """The hooks after an iteration, then its safe point (a checkpoint every
        ``checkpoint_every`` iterations and at the last); whether the callback stops the run."""
        info = self._after_iteration(hooks)
        every = self.config.run.checkpoint_every
        self._safe_point(hooks, info, due=bool(every and self.iteration % every == 0)
                         or self.iteration == iterations)
        return stop_requested(callback, info)

    def _collect_async(self, exchange) -> list[dict]:
        try:
            return exchange()
        except NonFiniteActionError as exc:
            self.guard.stop(f"the policy's actions became non-finite ({exc})", self.iteration)

    def _settle(self) -> None:
        """Before the run's state is read (a checkpoint): the asynchronous samplers' chunks
        in flight are waited for and stored, so the buffer and counters hold all of them."""
        if self.config.run.sampler == "ray-async":
            version = int(jax.device_get(self.state.step))
            for chunk in self._collect_async(lambda: self.sampler.drain(version)):
                self.buffer.add(chunk)

    def state_dict(self, include_buffer: bool | None = None, episodes: bool = False):
        self._settle()
        return super().state_dict(include_buffer, episodes)

    def _minibatch(self, k: int) -> Batch:
        """One minibatch from the buffer, or k of them stacked for ``multi_step``."""
        size = self.config.run.batch_size
        if k == 1:
            return Batch(**self.buffer.sample(self.rng, size))
        many = [self.buffer.sample(self.rng, size) for _ in range(k)]
        return Batch(**{f: np.stack([b[f] for b in many]) for f in many[0]})

    def _update(self, state, batch: Batch, phase: int):
        """The loop's update: one step (``phase``: the updates ``state`` has had, known on
        the host) or, with ``updates_per_iteration`` k > 1, k steps in one call on ``batch``
        stacked k deep. The state is donated when the host acts (its policy is fetched)."""
        if self.config.run.updates_per_iteration == 1:
            return self.algo.step(state, batch, donate=self._host_acting, phase=phase)
        return self.algo.multi_step(state, batch, donate=self._host_acting)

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
        names = list(jax.eval_shape(update, self.state, batch)[1])
        return names + list(self.sampler.row_metric_names)  # the sampler's own columns

    # --- acting and collecting --------------------------------------------------------------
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

    def _collect(self, steps_per_env: int, policy) -> dict:
        try:
            return self.sampler.collect(steps_per_env, policy)
        except NonFiniteActionError as exc:
            self.guard.stop(f"the policy's actions became non-finite ({exc})", self.iteration)

    # --- the warm-up ----------------------------------------------------------------------
    def adopt(self, state, iteration: int, env_steps: int, random_warmup: bool = False) -> None:
        """Continue from trained parameters (``DSACT.load``): the state, the iteration and
        env-step counters carry on, and the policy-delay phase follows ``state.step``. With no
        replay buffer to continue, the warm-up is skipped: the loaded policy collects the
        ``batch_size`` samples the first minibatch needs, unless ``random_warmup`` asks for
        the usual uniform-random warm-up of ``warmup`` samples."""
        super().adopt(state, iteration, env_steps)
        self.random_warmup = bool(random_warmup)

    @staticmethod
    def check_env_step_budget(run, env_steps: int, random_warmup: bool) -> None:
        """A budget of env steps below the warm-up is refused before the run exists
        (:func:`~dsact.training.components.check_env_step_budget`)."""
        check_env_step_budget(run, env_steps, random_warmup)

    def warmup_steps_left(self) -> int:
        """Env steps the warm-up still collects before the first update
        (:func:`~dsact.training.components.warmup_env_steps`); 0 once the buffer holds them."""
        held = self.buffer.total_added if self.random_warmup else len(self.buffer)
        return warmup_env_steps(self.config.run, self.random_warmup, held)

    def warmup(self) -> None:
        """Fill the buffer before the first update (:meth:`warmup_steps_left`), in chunks so
        that a stopping signal is honoured within a second or so."""
        rc = self.config.run
        policy = self._random_policy if self.random_warmup else self._policy(self.algo.policy_actor(self.state))
        steps = self.warmup_steps_left() // rc.num_envs
        if steps == 0:  # done (a resumed run): the returns since are the training's to log
            return
        while steps > 0:
            chunk = min(steps, _WARMUP_CHUNK)
            self.buffer.add(self._collect(chunk, policy))
            steps -= chunk
            if self.signals.received is not None:
                raise TrainingInterrupted(self.signals.received,
                                          self.checkpoint(keep_episodes=True)[0])
        self.sampler.pop_episode_returns()

    def iterations_for_env_steps(self, env_steps: int) -> int:
        """How many more iterations collect at least ``env_steps`` more env steps, the
        warm-up still to come included (``DSACT.learn(total_timesteps)``); at least 1. A
        budget smaller than that warm-up is refused: it would silently collect several
        times what was asked for."""
        warm = self.warmup_steps_left()
        check_env_step_budget(self.config.run, env_steps, self.random_warmup, warm)
        return max(1, math.ceil((env_steps - warm) / self.config.run.samples_per_iteration))

    # --- what a checkpoint adds -------------------------------------------------------------
    def buffered_in_checkpoint(self) -> int:
        return len(self.buffer) if self.config.run.checkpoint_buffer else 0

    def _rng_state(self) -> dict:
        return {"act_rng": json.dumps(self.act_rng.bit_generator.state)}

    def _load_rng_state(self, meta) -> None:
        if "act_rng" in meta:
            self.act_rng.bit_generator.state = json.loads(meta["act_rng"])

    def _load_buffer(self, arrays, meta, where: str = "state") -> None:
        if meta["buffer_included"]:
            try:
                self.buffer.load_state_dict(
                    {k[len("buffer/"):]: v for k, v in arrays.items() if k.startswith("buffer/")})
            except (KeyError, ValueError) as exc:  # another task's spaces, a smaller buffer
                raise ConfigError(f"{where}: its replay buffer does not fit this run's"
                                  f" ({exc})") from None
        elif int(meta["iteration"]) > 0:
            self.random_warmup = False  # no buffer: the trained policy refills a minibatch
