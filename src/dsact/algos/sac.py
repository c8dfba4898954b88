"""SAC (Haarnoja et al. 2018) and RAC-SAC (Li et al. 2023) in DSAC-T's architecture.

Same networks (3 x 256 GELU), tanh-Gaussian policy, optimisers, policy delay and temperature
rule as DSAC-T; the critics are plain Q functions trained on the soft TD target

    y = r + gamma (1 - d) (Q_agg(s', a') - alpha log pi(a'|s')),   a' ~ pi(.|s'),

where a' comes from the current policy (as in SAC; DSAC-T draws it from a target policy) and
Q_agg is the twin minimum (SAC), the single critic (twin_critics off), or, for RAC-SAC, the
ensemble's ``mean - beta * std`` with a per-sample beta that is also an input of the actor and
of every critic (Universal Value Function Approximators), so one network pair learns the whole
family of confidence bounds. The actor maximises Q_agg(s, a~pi) - alpha log pi with the same
aggregation. Acting uses beta = ``rac_act_beta``.

RAC-SAC, what we followed: Li, Wang, Tang, Wang, "Balancing Value Underestimation and
Overestimation with Realistic Actor-Critic" (arXiv 2110.09712): uncertainty-punished Q-learning
(ensemble mean minus beta times ensemble std in target and actor) with UVFA conditioning on
beta. Our settings: 10 critics, beta ~ U(0, 1), act with beta = 0 (the optimistic end), one
temperature for all beta, and DSAC-T's shared hyperparameters (lr, delay, tau) rather than the
RAC paper's high update-to-data ratio, so that the comparison shares one protocol.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..config import SACConfig
from .. import networks as nets
from .base import Batch, OffPolicyAlgorithm, adam, init_critics, polyak


class SACState(NamedTuple):
    actor: Any
    critic: Any          # n critics: a tuple (n <= 2) or stacked (ensembles), see init_critics
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    log_alpha: jax.Array
    alpha_opt: Any
    step: jax.Array
    actor_steps: jax.Array
    key: jax.Array
    obs_stats: Any = None  # ObsStats with obs_norm (see base.py)


class SAC(OffPolicyAlgorithm):
    """SAC; with ``ensemble_size > 0``, RAC-SAC (see the module docstring)."""

    name = "sac"

    def __init__(self, cfg: SACConfig, obs_dim: int, act_low, act_high):
        super().__init__(cfg, obs_dim, act_low, act_high)
        self.rac = cfg.ensemble_size > 0
        self.n_critics = cfg.ensemble_size if self.rac else (2 if cfg.twin_critics else 1)
        self.extra = 1 if self.rac else 0  # the beta input
        self.target_entropy = (
            -float(self.act_dim) if cfg.target_entropy is None else float(cfg.target_entropy))
        self.actor_tx = adam(cfg.actor_lr, cfg.adam_beta1)
        self.critic_tx = adam(cfg.critic_lr, cfg.adam_beta1)
        self.alpha_tx = adam(cfg.alpha_lr)
        # (outputs, extra inputs) of the actor and of each critic
        self.actor_io = (2 * self.act_dim, self.extra)
        self.critic_io = (1, self.extra + self.act_dim)

    def init(self, key: jax.Array) -> SACState:
        cfg = self.cfg
        k_actor, k_critic, key = jax.random.split(key, 3)
        actor = self.init_actor(k_actor)
        critic = init_critics(k_critic, lambda k: self.init_net(k, *self.critic_io, critic=True),
                              self.n_critics)
        log_alpha = jnp.asarray(cfg.init_log_alpha, jnp.float32)
        return self.start_obs_stats(self.share_encoder(SACState(
            actor=actor, critic=critic, critic_target=self.target_copy(critic),
            actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
            log_alpha=log_alpha, alpha_opt=self.alpha_tx.init(log_alpha),
            step=jnp.zeros((), jnp.int32), actor_steps=jnp.zeros((), jnp.int32), key=key)))

    # --- RAC's beta input and the aggregation of the critics --------------------------------
    def with_beta(self, obs, beta):
        """obs with RAC's beta appended as one more feature (unchanged for SAC)."""
        return obs if beta is None else jnp.concatenate([obs, beta[:, None]], axis=-1)

    def aggregate(self, q, beta):
        """(n, B) critic values -> (B,): twin/single minimum, or RAC's mean - beta * std."""
        if beta is None:
            return jnp.min(q, axis=0)
        return jnp.mean(q, axis=0) - beta * jnp.std(q, axis=0)

    def _sample_beta(self, key, n):
        if not self.rac:
            return None
        return jax.random.uniform(key, (n,), jnp.float32, self.cfg.rac_beta_min,
                                  self.cfg.rac_beta_max)

    def act(self, actor_params, obs, key, deterministic: bool):
        if self.rac:
            obs = self.with_beta(obs, jnp.full(obs.shape[:1], self.cfg.rac_act_beta, jnp.float32))
        if deterministic:
            return nets.deterministic_action(actor_params, obs, **self._policy_kw())
        return nets.sample_action(actor_params, obs, key, **self._policy_kw())[0]

    def bias_probe(self, state, obs, key):
        beta = None
        if self.rac:
            beta = jnp.full(obs.shape[:1], self.cfg.rac_act_beta, jnp.float32)
            obs = self.with_beta(obs, beta)
        act, logp = nets.sample_action(state.actor, obs, key, **self._policy_kw())
        q = nets.q_values(state.critic, obs, act, self.cfg.activation, strides=self.conv_strides)
        return act, logp, self.aggregate(q, beta), jnp.exp(state.log_alpha)

    def extra_policy_inputs(self) -> tuple[float, ...]:
        return (float(self.cfg.rac_act_beta),) if self.rac else ()

    def host_act(self, actor_params, obs, rng):
        if self.rac:
            beta = np.full((obs.shape[0], 1), self.cfg.rac_act_beta, np.float32)
            obs = np.concatenate([obs, beta], axis=-1)
        return super().host_act(actor_params, obs, rng)

    # --- one update -------------------------------------------------------------------------
    def td_target(self, state: SACState, batch: Batch, beta, key):
        next_obs = self.with_beta(batch.next_obs, beta)
        next_act, next_logp = nets.sample_action(state.actor, next_obs, key, **self._policy_kw())
        q_next = nets.q_values(state.critic_target, next_obs, next_act, self.cfg.activation,
                               strides=self.conv_strides)
        soft = self.aggregate(q_next, beta) - jnp.exp(state.log_alpha) * next_logp
        return jax.lax.stop_gradient(
            batch.reward + self.cfg.gamma * (1.0 - batch.terminated) * soft)

    def critic_values(self, state: SACState, critic, batch: Batch, beta, key):
        """``(q, y, running)``: ``critic``'s values at the batch's pairs, the TD target and
        batch renormalisation's new running statistics (None without it). Without target
        networks, CrossQ's form: the next pairs (next actions from the online actor) go
        through ``critic`` in one forward pass with the current ones, and the target is built
        from its second half (see DSAC.critic_values)."""
        cfg, renorm = self.cfg, self.renorm_mode(state)
        obs, act = self.with_beta(batch.obs, beta), batch.action
        if not self.target_networks:
            next_obs = self.with_beta(batch.next_obs, beta)
            next_act, next_logp = nets.sample_action(state.actor, next_obs, key,
                                                     **self._policy_kw())
            obs = jnp.concatenate([obs, next_obs])
            act = jnp.concatenate([act, jax.lax.stop_gradient(next_act)])
        if renorm is None:
            q, running = nets.q_values(critic, obs, act, cfg.activation, train_encoder=True,
                                       strides=self.conv_strides), None
        else:
            q, running = nets.q_values_train(critic, obs, act, cfg.activation, renorm,
                                               self.conv_strides)
        if self.target_networks:
            return q, self.td_target(state, batch, beta, key), running
        n = batch.reward.shape[0]
        soft = self.aggregate(q[:, n:], beta) - jnp.exp(state.log_alpha) * next_logp
        y = jax.lax.stop_gradient(batch.reward + cfg.gamma * (1.0 - batch.terminated) * soft)
        return q[:, :n], y, running

    def _step(self, state: SACState, batch: Batch, phase: int | None = None):
        key, k_next, k_actor, k_beta = jax.random.split(state.key, 4)
        beta = self._sample_beta(k_beta, batch.reward.shape[0])
        obs = self.with_beta(batch.obs, beta)

        def critic_loss(critic):
            q, y, running = self.critic_values(state, critic, batch, beta, k_next)
            return jnp.sum(0.5 * jnp.mean((q - y) ** 2, axis=-1)), (q, y, running)

        (loss, (q, y, running)), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            state.critic)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic)
        critic = self.with_running_stats(
            jax.tree_util.tree_map(jnp.add, state.critic, updates), running)
        state = state._replace(critic=critic, critic_opt=critic_opt, key=key)
        state, actor_metrics = self.branch(
            self.actor_due(state, phase), self._actor_update, self._skip_actor,
            state, obs, beta, k_actor, self.with_beta(batch.next_obs, beta))
        metrics = {"critic_loss": loss / self.n_critics, "td_error": jnp.mean(jnp.abs(y - q)),
                   "q_mean": jnp.mean(q), **actor_metrics}
        return self.share_encoder(state._replace(step=state.step + 1)), metrics

    def _actor_update(self, state: SACState, obs, beta, key, next_obs=None):
        """The actor's and alpha's steps; ``obs``/``next_obs`` carry RAC's beta. The CAPS
        terms (:meth:`smoothness_penalty`) join the actor's loss."""
        cfg = self.cfg
        alpha = jnp.exp(state.log_alpha)

        def actor_loss(actor):
            act, logp, running = self.actor_sample(state, actor, obs, key)
            q = nets.q_values(state.critic, obs, act, cfg.activation, strides=self.conv_strides)
            smooth = self.smoothness_penalty(self.mean_action(actor), obs, next_obs, key)
            return jnp.mean(alpha * logp - self.aggregate(q, beta)) + smooth, (logp, running)

        (loss, (logp, running)), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor)
        logp = jax.lax.stop_gradient(logp)
        alpha_grad = -jnp.mean(logp + self.target_entropy)  # d/dlog_alpha of the alpha loss
        a_updates, alpha_opt = self.alpha_tx.update(alpha_grad, state.alpha_opt, state.log_alpha)
        log_alpha = state.log_alpha + a_updates
        state = state._replace(
            actor=self.with_running_stats(jax.tree_util.tree_map(jnp.add, state.actor, updates),
                                          running), actor_opt=actor_opt,
            log_alpha=log_alpha, alpha_opt=alpha_opt,
            critic_target=(polyak(cfg.tau, state.critic_target, state.critic)
                           if self.target_networks else None),
            actor_steps=state.actor_steps + 1)
        return state, {"actor_loss": loss, "entropy": -jnp.mean(logp), "alpha": jnp.exp(log_alpha)}

    def _skip_actor(self, state: SACState, obs, beta, key, next_obs=None):
        return state, {**self.skipped(("actor_loss", "entropy")), "alpha": jnp.exp(state.log_alpha)}
