"""The on-policy trainer (PPO, TRPO): collect a batch, prepare advantages, update, repeat.

It shares :class:`~dsact.training.base.TrainerBase`'s sampler, evaluation log, checkpoints
(``state_dict``), divergence guard, signal handling and safe points with the off-policy
loop; it has no replay buffer. What it calls on the algorithm is
:class:`dsact.algos.protocol.OnPolicyLearner`. One **iteration** is
one network update, as the paper counts for on-policy methods: a batch of ``rollout_steps``
env steps (split over ``num_envs``) feeds ``algo.updates_per_batch`` iterations (PPO:
ppo_epochs x minibatches; TRPO: 1). Evaluation happens every ``eval_every`` iterations;
checkpoints are written at batch boundaries only (the first one at or after each multiple of
``checkpoint_every``), so a resumed run continues exactly.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ..algos.onpolicy import Rollout, Samples
from .base import TrainerBase
from .hooks import Hook
from .session import Callback, stop_requested


class OnPolicyTrainer(TrainerBase):
    """Runs the on-policy protocol (batches of ``rollout_steps``) for PPO and TRPO."""

    on_policy = True

    def __init__(self, config, run_dir, env=None, eval_env=None, mode: str = "new", inputs=()):
        super().__init__(config, run_dir, env, eval_env, mode, inputs)
        self._sample = self.algo.make_sample_fn()

    def _metric_names(self) -> list[str]:
        z = lambda *s: np.zeros(s, np.float32)
        dummy = Samples(z(2, self.spec.obs_dim), z(2, self.spec.act_dim), z(2), z(2), z(2))
        _, m = jax.eval_shape(self.algo.step, self.state, dummy)
        return list(m)

    def collect_rollout(self) -> Rollout:
        rc = self.config.run
        steps, n = rc.rollout_steps // rc.num_envs, rc.num_envs
        us, logps = [], []
        actor = self.state.actor

        def policy(obs):
            self.act_calls += 1
            a, u, lp = self._sample(actor, obs, self.act_key, self.act_calls)
            us.append(u)
            logps.append(lp)
            return a

        data = self.sampler.collect(steps, policy, with_done=True)
        tm = lambda x: x.reshape((steps, n) + x.shape[1:])  # step-major rows -> (T, N, ...)
        u, logp = np.stack(jax.device_get(us)), np.stack(jax.device_get(logps))
        return Rollout(obs=tm(data["obs"]), u=u, logp=logp, reward=tm(data["reward"]),
                       next_obs=tm(data["next_obs"]), terminated=tm(data["terminated"]),
                       done=tm(data["done"]))

    def _minibatches(self, samples: Samples):
        """The minibatches of one batch, in update order (PPO reshuffles every epoch)."""
        m = samples.obs.shape[0]
        size = min(self.config.run.batch_size, m)
        per_epoch = max(1, m // size)
        total = self.algo.updates_per_batch(m, size)
        for j in range(total):
            if size == m:
                yield samples
                continue
            if j % per_epoch == 0:
                order = self.rng.permutation(m)
            idx = order[(j % per_epoch) * size:(j % per_epoch + 1) * size]
            yield Samples(*(x[idx] for x in samples))

    def _loop(self, iterations: int, callback: Callback | None, hooks: list[Hook]) -> None:
        every = self.config.run.checkpoint_every
        stop = False
        while self.iteration < iterations and not stop:
            samples = self.algo.prepare(self.state, self.collect_rollout())
            start = self.iteration
            info = None  # the last update's, handed to the callback one step late so that
            # the batch's last one can carry the checkpoint written after it
            for mb in self._minibatches(samples):
                if info is not None:
                    stop, info = stop_requested(callback, info), None
                if self.iteration >= iterations or stop:
                    break
                self.state, metrics = self.algo.step(self.state, mb)
                self.pending_metrics.append(metrics)
                info = self._after_iteration(hooks)
            # Checkpoints only at batch boundaries, so a resumed run continues exactly.
            crossed = bool(every and (self.iteration // every) > (start // every))
            self._safe_point(hooks, info if info is not None else {},
                             due=crossed or self.iteration == iterations)
            if info is not None:
                stop = stop_requested(callback, info)

    def iterations_for_env_steps(self, env_steps: int) -> int:
        """Iterations of the whole batches that collect at least ``env_steps`` env steps."""
        rc = self.config.run
        batches = max(1, math.ceil(env_steps / rc.rollout_steps))
        size = min(rc.batch_size, rc.rollout_steps)
        return batches * self.algo.updates_per_batch(rc.rollout_steps, size)
