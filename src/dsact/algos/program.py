"""How an off-policy update is compiled and run, apart from what it computes: one jitted
program per call shape (one update, k updates in a loop, one with and one without the
delayed actor step), with and without buffer donation. The losses are the algorithm's
``_step``; this module only decides how often and in which compiled form it runs (Brax's
``train.py`` to its ``losses.py``)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .batch import Batch


class UpdateProgram:
    """The compiled update of an algorithm that defines ``_train_step(state, batch, phase)``,
    ``cfg.policy_delay`` and ``cfg.actor_warmup``; :meth:`compile_programs` runs in its
    constructor."""

    def compile_programs(self) -> None:
        single = lambda state, batch, n: self._update_loop(  # noqa: E731
            state, jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], batch), n)
        # (plain, donating) pairs: a donating call may write the new state into the old
        # state's buffers, which saves XLA copying every leaf into the loop (1.07x at the
        # Humanoid shape, benchmarks/learner_ab.py), but the state passed in is deleted.
        self._loop = (jax.jit(self._update_loop), jax.jit(self._update_loop, donate_argnums=0))
        self._single = (jax.jit(single), jax.jit(single, donate_argnums=0))
        self._one = np.int32(1)
        self._phased: dict[tuple[bool, bool], Any] = {}

    def step(self, state, batch: Batch, donate: bool = False, phase: int | None = None):
        """One update: ``(state, batch) -> (state, metrics)``, jitted.

        ``donate=True`` lets the update reuse ``state``'s memory: faster, but ``state`` must
        not be used afterwards. ``phase``: the number of updates ``state`` has had (its
        ``step``), if the caller knows it without asking the device, as the trainer does.
        Then the delayed actor step is compiled in or out (two programs, whatever the
        delay: the losses read the phase only through :meth:`actor_due`, so every phase
        without the actor step is one program) instead of being chosen by ``lax.cond`` on
        the device, which spares copying every untouched array through the conditional
        (1.07x more at the Humanoid shape, benchmarks/learner_ab.py). A wrong ``phase`` puts
        the actor steps on the wrong iterations."""
        if phase is None:
            return self._single[donate](state, batch, self._one)
        slot = (bool(donate), self.actor_due(state, int(phase)))
        if slot not in self._phased:
            # one phase standing for all of its kind: the first one due (after the actor's
            # warm-up), or one not due (before it, or off the delay's multiples)
            delay, warmup = self.cfg.policy_delay, self.cfg.actor_warmup
            stand_in = -(-warmup // delay) * delay if slot[1] else (1 if delay > 1 else 0)
            fn = lambda state, batch, p=stand_in: self._train_step(  # noqa: E731
                state, Batch(*(jnp.asarray(x, jnp.float32) for x in batch)), phase=p)
            self._phased[slot] = jax.jit(fn, donate_argnums=0 if donate else ())
        return self._phased[slot](state, batch)

    def multi_step(self, state, batches: Batch, donate: bool = False):
        """``k`` updates in one call; ``batches`` carry a leading axis of size k. Bit for bit
        the same as k calls of :meth:`step` (same compiled loop body, see _update_loop)."""
        return self._loop[donate](state, batches, np.int32(batches.reward.shape[0]))

    def _update_loop(self, state, batches: Batch, n):
        """``n`` updates (``n`` a traced int, batches stacked on a leading axis).

        ``step`` and ``multi_step`` both run this loop; because ``n`` is a runtime value, XLA
        can neither unroll nor inline it, so the update body compiles identically for any k
        and k single steps equal one k-step call bit for bit. Metrics are averaged over the
        loop; NaN entries (iterations without an actor update) are left out of the average
        (NaN if there were none)."""
        batches = Batch(*(jnp.asarray(x, jnp.float32) for x in batches))
        first = jax.tree_util.tree_map(lambda x: x[0], batches)
        names = jax.eval_shape(self._train_step, state, first)[1]
        zeros = {k: (jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)) for k in names}

        def body(i, carry):
            state, sums = carry
            batch = jax.tree_util.tree_map(
                lambda x: jax.lax.dynamic_index_in_dim(x, i, keepdims=False), batches)
            state, metrics = self._train_step(state, batch)
            sums = {k: (sums[k][0] + jnp.where(jnp.isnan(v), 0.0, v),
                        sums[k][1] + jnp.where(jnp.isnan(v), 0.0, 1.0))
                    for k, v in metrics.items()}
            return state, sums

        state, sums = jax.lax.fori_loop(0, n, body, (state, zeros))
        return state, {k: s / c for k, (s, c) in sums.items()}

    def actor_due(self, state, phase: int | None):
        """Whether this update includes the delayed actor/alpha/target step: a Python bool when
        ``phase`` is given (see :meth:`step`), else a traced bool from ``state.step``."""
        warmup = self.cfg.actor_warmup
        if phase is None:
            due = state.step % self.cfg.policy_delay == 0
            return due & (state.step >= warmup) if warmup else due
        return phase % self.cfg.policy_delay == 0 and phase >= warmup

    @staticmethod
    def branch(pred, true_fn, false_fn, *operands):
        """``lax.cond``, or just the chosen function when ``pred`` is a Python bool."""
        if isinstance(pred, bool):
            return (true_fn if pred else false_fn)(*operands)
        return jax.lax.cond(pred, true_fn, false_fn, *operands)

    @staticmethod
    def skipped(names: tuple[str, ...]) -> dict:
        nan = jnp.full((), jnp.nan, jnp.float32)
        return {k: nan for k in names}
