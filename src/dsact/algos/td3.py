"""TD3 (Fujimoto et al. 2018) and DDPG (Lillicrap et al. 2016) as one algorithm with switches.

Deterministic policy a = center + half_range * tanh(mlp(s)), Gaussian exploration noise
N(0, (exploration_noise * half_range)^2) clipped to the box (spec: 0.1). The critic target is

    y = r + gamma (1 - d) Q_agg(s', a'),   a' = clip(pi_bar(s') + eps, low, high),

with eps = clip(N(0, target_noise^2), -target_noise_clip, +target_noise_clip) * half_range when
``target_policy_smoothing`` is on (TD3) and eps = 0 otherwise (DDPG), and Q_agg the minimum of
the twin target critics (TD3's clipped double Q, ``twin_critics``) or the single one (DDPG).
The actor maximises Q_1(s, pi(s)) every ``policy_delay`` iterations (TD3: 2, DDPG: 1), and the
target actor and critics are Polyak-averaged on those iterations.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..config import ConfigError, TD3Config
from .. import networks as nets
from .base import Batch, OffPolicyAlgorithm, adam, init_critics, polyak


class TD3State(NamedTuple):
    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    step: jax.Array
    actor_steps: jax.Array
    key: jax.Array
    obs_stats: Any = None  # ObsStats with obs_norm (see base.py)


class TD3(OffPolicyAlgorithm):
    """TD3; with the ``ddpg`` preset (single critic, no smoothing, delay 1), DDPG."""

    name = "td3"

    def __init__(self, cfg: TD3Config, obs_dim: int, act_low, act_high):
        super().__init__(cfg, obs_dim, act_low, act_high)
        self.n_critics = 2 if cfg.twin_critics else 1
        self.actor_tx = adam(cfg.actor_lr, cfg.adam_beta1)
        self.critic_tx = adam(cfg.critic_lr, cfg.adam_beta1)
        center, half = self.bounds
        self.low, self.high = center - half, center + half
        if self.batch_renorm or self.actor_batch_renorm or not self.target_networks:
            raise ConfigError("critic_norm / actor_norm batchrenorm and target_networks off"
                              " (CrossQ's form) are for the DSAC family, sac and rac-sac;"
                              " td3/ddpg keep their target networks")

    def init(self, key: jax.Array) -> TD3State:
        k_actor, k_critic, key = jax.random.split(key, 3)
        actor = self.init_net(k_actor, self.act_dim)
        critic = init_critics(k_critic, lambda k: self.init_net(k, 1, self.act_dim, critic=True),
                              self.n_critics)
        copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)
        return self.start_obs_stats(self.share_encoder(TD3State(
            actor=actor, critic=critic, actor_target=copy(actor), critic_target=copy(critic),
            actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
            step=jnp.zeros((), jnp.int32), actor_steps=jnp.zeros((), jnp.int32), key=key)))

    def act(self, actor_params, obs, key, deterministic: bool):
        a = nets.deterministic_policy(actor_params, obs, self.bounds, self.cfg.activation,
                                      strides=self.conv_strides)
        if deterministic:
            return a
        noise = self.cfg.exploration_noise * self.bounds[1] * jax.random.normal(key, a.shape)
        return jnp.clip(a + noise, self.low, self.high)

    def bias_probe(self, state, obs, key):
        act = self.act(state.actor, obs, key, deterministic=False)  # the exploration policy
        q = nets.q_values(state.critic, obs, act, self.cfg.activation, strides=self.conv_strides)
        zero = jnp.zeros(obs.shape[:1], jnp.float32)
        return act, zero, jnp.min(q, axis=0), jnp.zeros((), jnp.float32)

    def host_act(self, actor_params, obs, rng):
        center, half = self.bounds
        a = center + half * np.tanh(nets.mlp_numpy(actor_params, obs, self.cfg.activation,
                                                   self.conv_strides))
        a = a + self.cfg.exploration_noise * half * rng.standard_normal(a.shape, np.float32)
        return np.clip(a, self.low, self.high).astype(np.float32)

    def target_action(self, actor_target, next_obs, key):
        """pi_bar(s') plus TD3's clipped smoothing noise (none for DDPG), inside the box."""
        cfg = self.cfg
        a = nets.deterministic_policy(actor_target, next_obs, self.bounds, cfg.activation,
                                      strides=self.conv_strides)
        if not cfg.target_policy_smoothing:
            return a
        eps = jnp.clip(cfg.target_noise * jax.random.normal(key, a.shape),
                       -cfg.target_noise_clip, cfg.target_noise_clip) * self.bounds[1]
        return jnp.clip(a + eps, self.low, self.high)

    def td_target(self, state: TD3State, batch: Batch, key):
        next_act = self.target_action(state.actor_target, batch.next_obs, key)
        q_next = nets.q_values(state.critic_target, batch.next_obs, next_act, self.cfg.activation,
                               strides=self.conv_strides)
        y = batch.reward + self.cfg.gamma * (1.0 - batch.terminated) * jnp.min(q_next, axis=0)
        return jax.lax.stop_gradient(y)

    def _step(self, state: TD3State, batch: Batch, phase: int | None = None):
        cfg = self.cfg
        key, k_target = jax.random.split(state.key)
        y = self.td_target(state, batch, k_target)

        def critic_loss(critic):
            q = nets.q_values(critic, batch.obs, batch.action, cfg.activation,
                              train_encoder=True, strides=self.conv_strides)
            return jnp.sum(0.5 * jnp.mean((q - y) ** 2, axis=-1)), q

        (loss, q), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic)
        state = state._replace(critic=jax.tree_util.tree_map(jnp.add, state.critic, updates),
                               critic_opt=critic_opt, key=key)
        state, actor_metrics = self.branch(
            self.actor_due(state, phase), self._actor_update,
            lambda s, o, n, k: (s, self.skipped(("actor_loss",))), state, batch.obs,
            batch.next_obs, k_target)
        metrics = {"critic_loss": loss / self.n_critics, "td_error": jnp.mean(jnp.abs(y - q)),
                   "q_mean": jnp.mean(q), **actor_metrics}
        return self.share_encoder(state._replace(step=state.step + 1)), metrics

    def _actor_update(self, state: TD3State, obs, next_obs=None, key=None):
        """The actor's step against Q_1, with the CAPS terms (:meth:`smoothness_penalty`;
        ``key``: the update's target-noise key, folded for the spatial noise)."""
        cfg = self.cfg
        first = state.critic[:1]  # TD3: Q_1 only

        def actor_loss(actor):
            mu = lambda o: nets.deterministic_policy(  # noqa: E731
                self.actor_in_loss(actor), o, self.bounds, cfg.activation,
                train_encoder=not self.shared_encoder, strides=self.conv_strides)
            a = mu(obs)
            smooth = self.smoothness_penalty(mu, obs, next_obs, key)
            q = nets.q_values(first, obs, a, cfg.activation, strides=self.conv_strides)
            return -jnp.mean(q) + smooth

        loss, grads = jax.value_and_grad(actor_loss)(state.actor)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor)
        actor = jax.tree_util.tree_map(jnp.add, state.actor, updates)
        state = state._replace(
            actor=actor, actor_opt=actor_opt,
            actor_target=polyak(cfg.tau, state.actor_target, actor),
            critic_target=polyak(cfg.tau, state.critic_target, state.critic),
            actor_steps=state.actor_steps + 1)
        return state, {"actor_loss": loss}
