"""The DSAC family -- DSAC-T, DSACv1 and the paper's ablations -- as one algorithm with switches.

Read top to bottom: targets (eqs. (3)-(5) of docs/algorithm.md), the critic's surrogate loss
whose gradient is eq. (8), the moving averages b and omega (eqs. (6), (7)), the actor (eq. (11)),
the temperature (eq. (12)), the Polyak targets (eq. (13)). ``step`` is one pure function
``(state, batch) -> (state, metrics)``, jitted; the actor/alpha/target work is computed only on
the iterations where it is applied (policy delay): behind a ``lax.cond``, or compiled in or out
when the caller passes the update's phase (see ``OffPolicyAlgorithm.step``).
"""

from __future__ import annotations

from statistics import NormalDist
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from ..config import DSACConfig
from .. import networks as nets
from .base import Batch, OffPolicyAlgorithm, adam, init_critics, polyak


def cvar_lambda(beta: float) -> float:
    """The ``risk_lambda`` whose Q - lambda sigma is the CVaR at level ``beta`` (the mean of the
    worst beta fraction of returns) of a Gaussian N(Q, sigma^2): phi(Phi^-1(beta)) / beta,
    e.g. 1.755 at beta = 0.1; 0 at beta = 1 (the mean)."""
    if not 0.0 < beta <= 1.0:
        raise ValueError(f"the CVaR level beta must be in (0, 1]; got {beta}")
    if beta == 1.0:
        return 0.0
    unit = NormalDist()
    return unit.pdf(unit.inv_cdf(beta)) / beta


def huber(x, delta):
    """0.5 x^2 for |x| < delta, else delta (|x| - delta / 2) (torch's huber_loss)."""
    a = jnp.abs(x)
    return jnp.where(a < delta, 0.5 * x**2, delta * (a - 0.5 * delta))


def gaussian_nll(y, q, sigma, epsilon):
    """Mean Gaussian NLL of ``y`` under N(q, sigma^2 + epsilon), up to the constant.

    Logged as ``critic_loss``; a diagnostic, not what the update minimises. The epsilon is
    the one in the gradient's coefficients, so a few samples whose sigma underflows towards
    0 (softplus) do not blow the figure up while the update, whose coefficients that epsilon
    bounds, is healthy."""
    var = sigma**2 + epsilon
    return jnp.mean(0.5 * (y - q) ** 2 / var + 0.5 * jnp.log(var))


class TrainState(NamedTuple):
    """Everything the update reads and writes; a checkpoint is this pytree (plus the buffer)."""
    actor: Any
    critic: Any              # a tuple of n_critics (2 or 1) parameter trees
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    log_alpha: jax.Array
    alpha_opt: Any
    sigma_mean: jax.Array    # (n_critics,) moving average m_i of E[sigma_i]; b_i = xi * m_i
    sigma_sq_mean: jax.Array  # (n_critics,) moving average of E[sigma_i^2]; paper's omega_i
    step: jax.Array          # critic updates done (= iterations' updates)
    actor_steps: jax.Array   # actor / alpha / target updates done
    key: jax.Array
    obs_stats: Any = None  # ObsStats with obs_norm (see base.py)


class DSAC(OffPolicyAlgorithm):
    """DSAC-T and its relatives on a continuous action box.

    ``obs_dim``: flat observation size. ``act_low``/``act_high``: the action bounds (any finite,
    possibly asymmetric box). Methods: :meth:`init`, :meth:`step` (jitted), :meth:`act`.
    """

    name = "dsac"
    #: Metrics that describe the update but are not used by it; the divergence guard ignores
    #: them (it judges the state and the quantities the update uses).
    diagnostic_metrics = ("critic_loss",)

    def __init__(self, cfg: DSACConfig, obs_dim: int, act_low, act_high):
        super().__init__(cfg, obs_dim, act_low, act_high)
        self.n_critics = 2 if cfg.twin_critics else 1
        self.target_entropy = (
            -float(self.act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        )
        self.actor_tx = adam(cfg.actor_lr, cfg.adam_beta1)
        self.critic_tx = adam(cfg.critic_lr, cfg.adam_beta1)
        self.alpha_tx = adam(cfg.alpha_lr)
        # (outputs, extra inputs) of the actor and of each critic: the Gaussian's mean and
        # log-std per action dimension; Q and sigma of the (s, a) pair given as input
        self.actor_io, self.critic_io = (2 * self.act_dim, 0), (2, self.act_dim)

    # --- construction ----------------------------------------------------------------------
    def init(self, key: jax.Array) -> TrainState:
        cfg = self.cfg
        k_actor, k_critic, key = jax.random.split(key, 3)
        actor = self.init_actor(k_actor)
        critic = init_critics(k_critic, lambda k: self.init_net(k, *self.critic_io, critic=True),
                              self.n_critics)
        log_alpha = jnp.asarray(cfg.init_log_alpha, jnp.float32)
        state = TrainState(
            actor=actor, critic=critic,
            actor_target=self.target_copy(actor), critic_target=self.target_copy(critic),
            actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
            log_alpha=log_alpha, alpha_opt=self.alpha_tx.init(log_alpha),
            sigma_mean=jnp.zeros((self.n_critics,), jnp.float32),
            sigma_sq_mean=jnp.zeros((self.n_critics,), jnp.float32),
            step=jnp.zeros((), jnp.int32), actor_steps=jnp.zeros((), jnp.int32), key=key,
        )
        return self.start_obs_stats(self.share_encoder(state))

    # --- acting ----------------------------------------------------------------------------
    def act(self, actor_params, obs, key, deterministic: bool):
        """Actions for a batch of observations (jitted by :meth:`make_act_fn`)."""
        if deterministic:
            return nets.deterministic_action(actor_params, obs, **self._policy_kw())
        return nets.sample_action(actor_params, obs, key, **self._policy_kw())[0]

    def bias_probe(self, state, obs, key):
        act, logp = nets.sample_action(state.actor, obs, key, **self._policy_kw())
        q, _ = nets.critics_apply(state.critic, obs, act, self.cfg.activation,
                                  strides=self.conv_strides)
        return act, logp, jnp.min(q, axis=0), jnp.exp(state.log_alpha)

    # --- targets (eqs. (3)-(5)) --------------------------------------------------------------
    def targets(self, state: TrainState, batch: Batch, key):
        """``(y_q, y_z)``, each (B,): a' ~ target policy, then :meth:`soft_targets`."""
        k_act, k_z = jax.random.split(key)
        next_act, next_logp = nets.sample_action(
            state.actor_target, batch.next_obs, k_act, **self._policy_kw())
        q_next, std_next = nets.critics_apply(
            state.critic_target, batch.next_obs, next_act, self.cfg.activation,
            strides=self.conv_strides)  # (n, B)
        noise = jax.random.normal(k_z, batch.reward.shape)
        return self.soft_targets(q_next, std_next, next_logp, batch.reward, batch.terminated,
                                 jnp.exp(state.log_alpha), noise)

    def soft_targets(self, q_next, std_next, next_logp, reward, terminated, alpha, noise):
        """y_q and y_z from the target critics' outputs ``q_next, std_next`` (n, B).

        i_bar = argmin_i Q_bar_i(s', a') per sample; y_z samples Z from the SAME critic i_bar
        as y_q: Z = Q_bar + clip(noise, -c, c) * sigma_bar. ``terminated`` (not truncation)
        stops the bootstrap."""
        cfg = self.cfg
        i_bar = jnp.argmin(q_next, axis=0)
        q_min = jnp.take_along_axis(q_next, i_bar[None], axis=0)[0]
        std_min = jnp.take_along_axis(std_next, i_bar[None], axis=0)[0]
        z_min = q_min + jnp.clip(noise, -cfg.target_sample_clip, cfg.target_sample_clip) * std_min
        discount = cfg.gamma * (1.0 - terminated)
        y_q = reward + discount * (q_min - alpha * next_logp)
        y_z = reward + discount * (z_min - alpha * next_logp)
        return jax.lax.stop_gradient(y_q), jax.lax.stop_gradient(y_z)

    # --- moving averages of sigma ------------------------------------------------------------
    def update_sigma_averages(self, state: TrainState, sigma):
        """The recurrences (6), per critic, started from the first batch."""
        tau = self.cfg.tau
        batch_mean = jnp.mean(sigma, axis=-1)
        batch_sq = jnp.mean(sigma**2, axis=-1)
        first = state.step == 0
        m = jnp.where(first, batch_mean, tau * batch_mean + (1 - tau) * state.sigma_mean)
        m2 = jnp.where(first, batch_sq, tau * batch_sq + (1 - tau) * state.sigma_sq_mean)
        return m, m2

    def bound_and_weight(self, sigma_mean, sigma_sq_mean):
        """Per-critic clipping bound b_i and gradient weight omega_i (incl. eps_omega)."""
        cfg = self.cfg
        if not cfg.variance_adjustment:
            return jnp.full_like(sigma_mean, cfg.fixed_bound), jnp.ones_like(sigma_mean)
        b = cfg.xi * sigma_mean  # = moving average of xi * E[sigma]
        omega = sigma_sq_mean if cfg.critic_loss == "paper" else sigma_mean**2
        return b, omega + cfg.epsilon_omega

    # --- critic surrogate loss (eq. (8); the official variants (7), (9)) ---------------------
    def critic_surrogate(self, q, sigma, y_q, y_z, b, weight):
        """Scalar whose gradient w.r.t. (q, sigma) is the paper's critic gradient (or a named
        variant's). ``q, sigma``: (n, B); ``y_q, y_z``: (B,); ``b, weight``: (n,).
        Coefficients are stop-gradient constants, so only grad Q and grad sigma survive."""
        cfg = self.cfg
        sg = jax.lax.stop_gradient
        q_d, s_d = sg(q), sg(sigma)
        b, weight = sg(b)[:, None], sg(weight)[:, None]
        y_mean = y_q if cfg.expected_value_substitution else y_z
        clipped = jnp.clip(y_z, q_d - b, q_d + b)  # C(y_z; b) of eq. (8)
        if cfg.variance_adjustment and cfg.critic_loss == "official-2025":
            delta = cfg.huber_delta
            ratio = jnp.clip(sg(weight - cfg.epsilon_omega) / (s_d**2 + cfg.epsilon), 0.1, 10.0)
            mean_term = huber(q - y_mean, delta)  # grad: clip(q - y, -delta, delta)
            var_coef = (s_d**2 - huber(q_d - clipped, delta)) / (s_d + cfg.epsilon)
            per_sample = ratio * (mean_term + sg(var_coef) * sigma)
            return jnp.sum(jnp.mean(per_sample, axis=-1))
        eps = cfg.epsilon if cfg.variance_adjustment else 0.0
        mean_coef = -(y_mean - q_d) / (s_d**2 + eps)
        var_coef = -((clipped - q_d) ** 2 - s_d**2) / (s_d**3 + eps)
        per_sample = sg(mean_coef) * q + sg(var_coef) * sigma
        return jnp.sum(weight[:, 0] * jnp.mean(per_sample, axis=-1))

    # --- one update --------------------------------------------------------------------------
    def critic_values(self, state: TrainState, critic, batch: Batch, key):
        """``(q, sigma, y_q, y_z, running)`` of the critic's loss: ``critic``'s values at the
        batch's pairs and the targets, with batch renormalisation's new running statistics
        (None without it). With target networks the targets are :meth:`targets`; without,
        CrossQ's form: the next pairs, next actions from the online actor, go through
        ``critic`` in one forward pass with the current ones (one set of batch statistics
        for both), and the targets are built from that pass's second half."""
        cfg, renorm = self.cfg, self.renorm_mode(state)
        obs, act = batch.obs, batch.action
        if not self.target_networks:
            k_act, k_z = jax.random.split(key)
            next_act, next_logp = nets.sample_action(state.actor, batch.next_obs, k_act,
                                                     **self._policy_kw())
            obs = jnp.concatenate([obs, batch.next_obs])
            act = jnp.concatenate([act, jax.lax.stop_gradient(next_act)])
        if renorm is None:
            (q, sigma), running = nets.critics_apply(critic, obs, act, cfg.activation,
                                                     train_encoder=True,
                                                     strides=self.conv_strides), None
        else:
            (q, sigma), running = nets.critics_apply_train(critic, obs, act, cfg.activation,
                                                           renorm, self.conv_strides)
        if self.target_networks:
            y_q, y_z = self.targets(state, batch, key)
            return q, sigma, y_q, y_z, running
        n = batch.reward.shape[0]
        noise = jax.random.normal(k_z, batch.reward.shape)
        y_q, y_z = self.soft_targets(q[:, n:], sigma[:, n:], next_logp, batch.reward,
                                     batch.terminated, jnp.exp(state.log_alpha), noise)
        return q[:, :n], sigma[:, :n], y_q, y_z, running

    def _step(self, state: TrainState, batch: Batch, phase: int | None = None):
        cfg = self.cfg
        key, k_target, k_actor = jax.random.split(state.key, 3)

        def critic_loss(critic):
            q, sigma, y_q, y_z, running = self.critic_values(state, critic, batch, k_target)
            m, m2 = self.update_sigma_averages(state, jax.lax.stop_gradient(sigma))
            b, weight = self.bound_and_weight(m, m2)
            loss = self.critic_surrogate(q, sigma, y_q, y_z, b, weight)
            return loss, (q, sigma, y_q, m, m2, b, weight, running)

        grads, (q, sigma, y_q, m, m2, b, weight, running) = jax.grad(
            critic_loss, has_aux=True)(state.critic)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic)
        critic = self.with_running_stats(optax.apply_updates(state.critic, updates), running)

        # Actor and temperature only every policy_delay-th iteration. By default their
        # gradients use the critics from before this iteration's critic step, as the authors'
        # code does; then nothing in the actor's step waits for the critic's, and XLA runs the
        # two side by side.
        do_actor = self.actor_due(state, phase)
        actor_critic = critic if cfg.sequential_updates else state.critic
        (actor, actor_opt, log_alpha, alpha_opt), actor_metrics = self.branch(
            do_actor, self._actor_update, self._skip_actor, state, actor_critic, batch.obs,
            k_actor, batch.next_obs)
        # Targets follow the updated networks, on the same iterations.
        actor_target, critic_target = self.branch(
            do_actor,
            lambda: (polyak(cfg.tau, state.actor_target, actor),
                     polyak(cfg.tau, state.critic_target, critic)),
            lambda: (state.actor_target, state.critic_target)
        ) if self.target_networks else (None, None)
        state = state._replace(
            critic=critic, critic_opt=critic_opt, sigma_mean=m, sigma_sq_mean=m2, key=key,
            actor=actor, actor_opt=actor_opt, log_alpha=log_alpha, alpha_opt=alpha_opt,
            actor_target=actor_target, critic_target=critic_target,
            actor_steps=state.actor_steps + jnp.asarray(do_actor, jnp.int32))

        metrics = {
            "critic_loss": gaussian_nll(y_q, q, sigma, cfg.epsilon if cfg.variance_adjustment else 0.0),
            "td_error": jnp.mean(jnp.abs(y_q - q)),
            **actor_metrics,
        }
        for i in range(self.n_critics):
            metrics[f"q_mean_{i + 1}"] = jnp.mean(q[i])
            metrics[f"sigma_mean_{i + 1}"] = jnp.mean(sigma[i])
            metrics[f"sigma_min_{i + 1}"] = jnp.min(sigma[i])
            metrics[f"b_{i + 1}"] = b[i]
            metrics[f"omega_{i + 1}"] = weight[i]
        return self.share_encoder(state._replace(step=state.step + 1)), metrics

    def _actor_update(self, state: TrainState, critic, obs, key, next_obs=None):
        """The actor's step (eq. (11), against ``critic``) and alpha's step (eq. (12), through
        log_alpha). With ``risk_lambda`` the actor's value of an action is the risk measure
        Q_i - risk_lambda * sigma_i of each critic's return distribution (twin minimum over
        those); its gradient then flows through sigma_i(s, a) too. The CAPS terms
        (:meth:`smoothness_penalty`, ``next_obs`` for the temporal one) join the loss."""
        cfg = self.cfg
        alpha = jnp.exp(state.log_alpha)

        def actor_loss(actor):
            act, logp, running = self.actor_sample(state, actor, obs, key)
            q, sigma = nets.critics_apply(critic, obs, act, cfg.activation,
                                          strides=self.conv_strides)
            if cfg.risk_lambda:  # compiled in only when set: the paper's update is unchanged
                q = q - cfg.risk_lambda * sigma
            q_min = jnp.min(q, axis=0)  # the twin minimum
            smooth = self.smoothness_penalty(self.mean_action(actor), obs, next_obs, key)
            return jnp.mean(alpha * logp - q_min) + smooth, (logp, running)

        (loss, (logp, running)), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor)
        actor = self.with_running_stats(optax.apply_updates(state.actor, updates), running)
        logp = jax.lax.stop_gradient(logp)
        alpha_grad = -jnp.mean(logp + self.target_entropy)
        a_updates, alpha_opt = self.alpha_tx.update(alpha_grad, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, a_updates)
        return ((actor, actor_opt, log_alpha, alpha_opt),
                {"actor_loss": loss, "entropy": -jnp.mean(logp), "alpha": jnp.exp(log_alpha)})

    def _skip_actor(self, state: TrainState, critic, obs, key, next_obs=None):
        return ((state.actor, state.actor_opt, state.log_alpha, state.alpha_opt),
                {**self.skipped(("actor_loss", "entropy")), "alpha": jnp.exp(state.log_alpha)})
