"""DSAC-T and SAC on a Discrete action space: a categorical policy, and critics with one output
per action (docs/algorithm.md, "Discrete actions", eqs. (D1)-(D5)).

The continuous updates carry over with every expectation over actions taken exactly, as a sum
over the n actions (no sampling noise where a sum is exact):

* the critic i maps s to Q_i(s, .) and sigma_i(s, .), one pair per action (2n outputs; SAC's:
  n); its loss reads the pair of the action taken, so DSAC-T's surrogate (eq. (8)), the moving
  averages b and omega and the clipping are those of :mod:`dsact.algos.dsac` unchanged;
* the target's mean (D1): y_q = r + gamma (1 - d) sum_a' pi(a'|s') [min_i Q_i(s', a') -
  alpha log pi(a'|s')], the soft value in closed form;
* the target's sample (D2): a' ~ pi(.|s'), i_bar = argmin_i Q_i(s', a'), z' = Q_i_bar(s', a') +
  clip(eps, -c, c) sigma_i_bar(s', a'), y_z = r + gamma (1 - d) (z' - alpha log pi(a'|s')):
  the return's spread, which sigma learns, includes the policy's own randomness;
* the actor (D3): J_pi = E_s sum_a pi(a|s) [alpha log pi(a|s) - min_i Q_i(s, a)] (with
  ``risk_lambda``, Q_i - lambda sigma_i);
* the temperature (D4): d/d log alpha = E_s[H(pi(.|s))] - H_bar, H the exact entropy, and
  H_bar = ``target_entropy`` or :data:`TARGET_ENTROPY_FRACTION` of the largest, log n.

Everything else is the continuous algorithm's: policy delay, Polyak targets (DSAC-T's target
policy gives pi in (D1), (D2); SAC's current one), CrossQ's form without target networks (the
next states go through the critic in one pass with the current ones), obs_norm, images.
The action is an index, stored in the replay buffer as one float; acting returns it as (B, 1).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import networks as nets
from ..policy.runtime import categorical_index
from .base import polyak
from .dsac import DSAC
from .sac import SAC

#: The default target entropy as a fraction of the largest, log(n_actions). 0.98 (Christodoulou
#: 2019) keeps the policy near uniform and its soft values near the uniform policy's; CleanRL's
#: discrete SAC uses 0.89. A lower fraction lets the temperature fall once the policy is sure;
#: with 0.5 the fast preset solves CartPole within a few thousand env steps
#: (docs/benchmarks/discrete.md); other fractions are not measured yet.
TARGET_ENTROPY_FRACTION = 0.5


def pick(table: jax.Array, index: jax.Array) -> jax.Array:
    """``table[..., b, index[b]]``: the entries of the actions taken, (..., B, n) -> (..., B)."""
    idx = jnp.broadcast_to(index[:, None], table.shape[:-1] + (1,))
    return jnp.take_along_axis(table, idx, axis=-1)[..., 0]


def soft_value(q_next, next_logp, alpha):
    """(D1)'s soft value of s', (B,): sum_a' pi(a'|s') [min_i Q_i(s', a') - alpha log pi(a'|s')]
    from the critics' tables ``q_next`` (n_critics, B, n_actions) and log pi(.|s')."""
    return jnp.sum(jnp.exp(next_logp) * (jnp.min(q_next, axis=0) - alpha * next_logp), axis=-1)


def head_outputs(critics, obs, activation: str, renorm=None, train_encoder: bool = False,
                 strides=nets.CONV_STRIDES):
    """``(outputs, running)``: every critic's raw outputs on ``obs``, (n_critics, B, outputs),
    and with ``renorm`` (batch renormalisation's train mode; the encoder, on images, trained)
    their new running statistics (None without it). ``strides``: the conv encoder's."""
    if renorm is not None:
        outs = [nets.renorm_head(p, obs, None, activation, renorm, strides) for p in critics]
        return jnp.stack([o for o, _ in outs]), tuple(r for _, r in outs)
    outs = []
    for p in critics:
        x, layers = nets.embed(p, obs, train_encoder, strides)
        outs.append(nets.mlp(layers, x, activation))
    return jnp.stack(outs), None


def gaussian_tables(out: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(Q, sigma) per action from a DSAC critic's 2n outputs: Q the first n, sigma the softplus
    of the last n (as the continuous critic's sigma)."""
    n = out.shape[-1] // 2
    return out[..., :n], jax.nn.softplus(out[..., n:])


class Categorical:
    """What a categorical policy adds to an off-policy algorithm: its sizes, its log-probabilities,
    acting (argmax or a draw), host acting from the same normal noise, the temperature's
    target. Composed before the continuous class, whose methods it replaces."""

    def categorical_setup(self, n_actions: int, critic_outputs: int) -> None:
        """Sizes and the target entropy (the settings' checks for a Discrete action space
        are :func:`dsact.config.resolve.check_for_actions`)."""
        cfg = self.cfg
        self.n_actions = int(n_actions)
        self.actor_io, self.critic_io = (self.n_actions, 0), (critic_outputs * self.n_actions, 0)
        self.target_entropy = (TARGET_ENTROPY_FRACTION * math.log(self.n_actions)
                               if cfg.target_entropy is None else float(cfg.target_entropy))

    def log_policy(self, actor, obs, train_encoder: bool = False) -> jax.Array:
        """log pi(.|s): (B, n_actions)."""
        x, layers = nets.embed(actor, obs, train_encoder, self.conv_strides)
        return jax.nn.log_softmax(nets.mlp(layers, x, self.cfg.activation), axis=-1)

    def act(self, actor_params, obs, key, deterministic: bool):
        """Action indices (B, 1) as floats: the most probable action, or a draw from pi."""
        logp = self.log_policy(actor_params, obs)
        index = (jnp.argmax(logp, axis=-1) if deterministic
                 else jax.random.categorical(key, logp, axis=-1))
        return index[:, None].astype(jnp.float32)

    def host_act(self, actor_params, obs, rng):
        """A draw from pi on the host (numpy), by inverting its CDF at Phi(z), z the one
        standard normal per observation that host acting draws for a 1-d action."""
        logits = nets.mlp_numpy(actor_params, obs, self.cfg.activation, self.conv_strides)
        return categorical_index(logits, rng.standard_normal((obs.shape[0], 1), np.float32))

    def entropy_and_grad(self, logp):
        """``(H, d/d log alpha)``: the mean exact entropy -sum pi log pi and the temperature's
        gradient E[H] - H_bar (D4)."""
        entropy = jnp.mean(-jnp.sum(jnp.exp(logp) * logp, axis=-1))
        return entropy, entropy - self.target_entropy

    def categorical_actor_step(self, state, q_min, obs):
        """(D3) against the action values ``q_min`` (B, n_actions; constants) and (D4):
        ``(actor, actor_opt, log_alpha, alpha_opt, metrics)``."""
        alpha = jnp.exp(state.log_alpha)

        def actor_loss(actor):
            logp = self.log_policy(self.actor_in_loss(actor), obs,
                                   train_encoder=not self.shared_encoder)
            return jnp.mean(jnp.sum(jnp.exp(logp) * (alpha * logp - q_min), axis=-1)), logp

        (loss, logp), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor)
        actor = jax.tree_util.tree_map(jnp.add, state.actor, updates)
        entropy, alpha_grad = self.entropy_and_grad(jax.lax.stop_gradient(logp))
        a_updates, alpha_opt = self.alpha_tx.update(alpha_grad, state.alpha_opt, state.log_alpha)
        log_alpha = state.log_alpha + a_updates
        metrics = {"actor_loss": loss, "entropy": entropy, "alpha": jnp.exp(log_alpha)}
        return actor, actor_opt, log_alpha, alpha_opt, metrics

    def sampled_next(self, logp, key):
        """a ~ pi (B,) and log pi(a) (B,) for the bias probe and the sampled target."""
        index = jax.random.categorical(key, logp, axis=-1)
        return index, pick(logp, index)

    def action_values(self, critics, obs):
        """Q of every critic and action, (n_critics, B, n_actions)."""
        raise NotImplementedError

    def bias_probe(self, state, obs, key):
        logp = self.log_policy(state.actor, obs)
        index, logp_a = self.sampled_next(logp, key)
        q = self.action_values(state.critic, obs)
        return (index[:, None].astype(jnp.float32), logp_a, jnp.min(pick(q, index), axis=0),
                jnp.exp(state.log_alpha))


class DiscreteDSAC(Categorical, DSAC):
    """The DSAC family (DSAC-T, DSACv1, the ablations) with a categorical policy: (D1)-(D4)."""

    name = "dsac-discrete"

    def __init__(self, cfg, obs_dim, n_actions: int):
        super().__init__(cfg, obs_dim, (0.0,), (float(n_actions) - 1.0,))
        self.categorical_setup(n_actions, critic_outputs=2)

    def tables(self, critics, obs, renorm=None, train_encoder: bool = False):
        """``((Q, sigma), running)``: Q and sigma of every critic and action, (n_critics, B,
        n_actions) each, and :func:`head_outputs`' running statistics."""
        out, running = head_outputs(critics, obs, self.cfg.activation, renorm, train_encoder,
                                    self.conv_strides)
        return gaussian_tables(out), running

    def action_values(self, critics, obs):
        return self.tables(critics, obs)[0][0]

    def expected_targets(self, q_next, std_next, next_logp, reward, terminated, alpha, key):
        """``(y_q, y_z)``, each (B,), from the critics' tables at s' (n, B, n_actions) and
        log pi(.|s') (B, n_actions): y_q by the exact sum (D1), y_z from one sampled a' (D2)
        through the continuous :meth:`soft_targets` (the same critic i_bar for its Q and
        sigma, the same clipped noise)."""
        k_act, k_z = jax.random.split(key)
        discount = self.cfg.gamma * (1.0 - terminated)
        y_q = jax.lax.stop_gradient(reward + discount * soft_value(q_next, next_logp, alpha))
        index, logp_a = self.sampled_next(next_logp, k_act)
        noise = jax.random.normal(k_z, reward.shape)
        _, y_z = self.soft_targets(pick(q_next, index), pick(std_next, index), logp_a, reward,
                                   terminated, alpha, noise)
        return y_q, y_z

    def targets(self, state, batch, key):
        next_logp = self.log_policy(state.actor_target, batch.next_obs)
        (q_next, std_next), _ = self.tables(state.critic_target, batch.next_obs)
        return self.expected_targets(q_next, std_next, next_logp, batch.reward,
                                     batch.terminated, jnp.exp(state.log_alpha), key)

    def critic_values(self, state, critic, batch, key):
        """As :meth:`DSAC.critic_values`, the pairs being (s, the action taken): the critics'
        tables read at the batch's action indices."""
        obs = batch.obs if self.target_networks else jnp.concatenate([batch.obs, batch.next_obs])
        (q, sigma), running = self.tables(critic, obs, self.renorm_mode(state),
                                          train_encoder=True)
        n = batch.reward.shape[0]
        index = batch.action[:, 0].astype(jnp.int32)
        q_a, sigma_a = pick(q[:, :n], index), pick(sigma[:, :n], index)
        if self.target_networks:
            y_q, y_z = self.targets(state, batch, key)
        else:  # CrossQ's form: the online actor's pi(.|s') and the pass's second half
            sg = jax.lax.stop_gradient
            y_q, y_z = self.expected_targets(
                sg(q[:, n:]), sg(sigma[:, n:]), self.log_policy(state.actor, batch.next_obs),
                batch.reward, batch.terminated, jnp.exp(state.log_alpha), key)
        return q_a, sigma_a, y_q, y_z, running

    def _actor_update(self, state, critic, obs, key, next_obs=None):
        """(D3) against ``critic`` and (D4)."""
        (q, sigma), _ = self.tables(critic, obs)
        if self.cfg.risk_lambda:
            q = q - self.cfg.risk_lambda * sigma
        q_min = jax.lax.stop_gradient(jnp.min(q, axis=0))  # (B, n_actions)
        actor, actor_opt, log_alpha, alpha_opt, metrics = self.categorical_actor_step(
            state, q_min, obs)
        return (actor, actor_opt, log_alpha, alpha_opt), metrics



class DiscreteSAC(Categorical, SAC):
    """Discrete SAC (Christodoulou 2019) in DSAC-T's architecture: Q tables, the exact soft
    value of the current policy in the target, (D3) and (D4) with the twin minimum."""

    name = "sac-discrete"

    def __init__(self, cfg, obs_dim, n_actions: int):
        super().__init__(cfg, obs_dim, (0.0,), (float(n_actions) - 1.0,))
        self.categorical_setup(n_actions, critic_outputs=1)

    def critic_values(self, state, critic, batch, beta, key):
        """``(q, y, running)`` as :meth:`SAC.critic_values`, Q read at the actions taken and
        y = r + gamma (1 - d) sum_a' pi(a'|s') [min_i Q_i(s', a') - alpha log pi(a'|s')]."""
        cfg = self.cfg
        obs = batch.obs if self.target_networks else jnp.concatenate([batch.obs, batch.next_obs])
        q, running = head_outputs(critic, obs, cfg.activation, self.renorm_mode(state),
                                  train_encoder=True, strides=self.conv_strides)
        n = batch.reward.shape[0]
        q_next = (self.action_values(state.critic_target, batch.next_obs)
                  if self.target_networks else q[:, n:])
        next_logp = self.log_policy(state.actor, batch.next_obs)
        soft = soft_value(q_next, next_logp, jnp.exp(state.log_alpha))
        y = jax.lax.stop_gradient(batch.reward + cfg.gamma * (1.0 - batch.terminated) * soft)
        return pick(q[:, :n], batch.action[:, 0].astype(jnp.int32)), y, running

    def _actor_update(self, state, obs, beta, key, next_obs=None):
        """(D3) against the critics' Q tables and (D4); then the Polyak targets."""
        cfg = self.cfg
        q_min = jax.lax.stop_gradient(jnp.min(self.action_values(state.critic, obs), axis=0))
        actor, actor_opt, log_alpha, alpha_opt, metrics = self.categorical_actor_step(
            state, q_min, obs)
        state = state._replace(
            actor=actor, actor_opt=actor_opt, log_alpha=log_alpha, alpha_opt=alpha_opt,
            critic_target=(polyak(cfg.tau, state.critic_target, state.critic)
                           if self.target_networks else None),
            actor_steps=state.actor_steps + 1)
        return state, metrics

    def action_values(self, critics, obs):
        return head_outputs(critics, obs, self.cfg.activation, strides=self.conv_strides)[0]
