"""PPO (Schulman et al. 2017) and TRPO (Schulman et al. 2015) on DSAC-T's networks.

Both use the same tanh-Gaussian policy network as DSAC-T (3 x 256 GELU, 2*dim(A) outputs; the
stored pre-tanh sample u gives exact log-probabilities of the squashed action) and a value
network V(s) of the same shape. A rollout of ``rollout_steps`` env steps (the spec's sample
batch, 2000) is turned into advantages by GAE(lambda) (:func:`gae`; truncation bootstraps from
V(final obs), termination does not), then:

* PPO: ``ppo_epochs`` passes over the batch in minibatches of ``batch_size`` (spec: 2000, the
  whole batch); each minibatch step is one **iteration** (one network update, as the paper
  counts): the clipped surrogate for the actor and 0.5 (V - R)^2 for the value network, each
  one Adam step.
* TRPO: one iteration per batch: the natural-gradient direction by conjugate gradient on
  Fisher-vector products of the mean KL (:func:`conjugate_gradient`), scaled to the KL bound
  ``max_kl``, then a backtracking line search that keeps the step only if the surrogate
  improves and KL <= max_kl (:func:`line_search`); then ``value_epochs`` full-batch Adam steps
  on the value network.

Advantages are normalised per (mini)batch. Each update is one pure jitted function of
(state, batch) -> (state, metrics), like every other algorithm here.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from ..config import PPOConfig, TRPOConfig
from .. import networks as nets
from .base import action_bounds, adam


class OnPolicyState(NamedTuple):
    actor: Any
    value: Any
    actor_opt: Any
    value_opt: Any
    step: jax.Array  # network updates (iterations) done
    key: jax.Array


class Rollout(NamedTuple):
    """Time-major (T, N) arrays from the sampler, N envs."""
    obs: jax.Array
    u: jax.Array          # pre-tanh action sample
    logp: jax.Array       # log pi_old(a|s) at collection time
    reward: jax.Array     # scaled reward
    next_obs: jax.Array   # the true next observation (final obs at episode ends)
    terminated: jax.Array
    done: jax.Array       # terminated or truncated: the advantage recursion stops here


class Samples(NamedTuple):
    """Flat (M,) samples ready for updates."""
    obs: jax.Array
    u: jax.Array
    logp: jax.Array
    adv: jax.Array
    ret: jax.Array


def gae(reward, value, next_value, terminated, done, gamma: float, lam: float):
    """Generalised advantage estimates over time-major (T, N) arrays.

    delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t);
    A_t = delta_t + gamma lam (1 - done_t) A_{t+1}, with A_T = 0 after the last step (its
    bootstrap is already in delta). Returns ``(advantages, returns = A + V)``."""
    delta = reward + gamma * (1.0 - terminated) * next_value - value

    def back(carry, x):
        d, dn = x
        adv = d + gamma * lam * (1.0 - dn) * carry
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, done), reverse=True)
    return adv, adv + value


def conjugate_gradient(matvec: Callable, b: jax.Array, iters: int, tol: float = 1e-10):
    """Solve A x = b for symmetric positive definite A given only ``matvec(v) = A v``."""
    def body(_, carry):
        x, r, p, rr = carry
        ap = matvec(p)
        alpha = rr / (jnp.dot(p, ap) + 1e-12)
        x, r = x + alpha * p, r - alpha * ap
        rr_new = jnp.dot(r, r)
        p = r + (rr_new / (rr + 1e-12)) * p
        done = rr < tol  # converged: freeze
        return (jnp.where(done, carry[0], x), jnp.where(done, carry[1], r),
                jnp.where(done, carry[2], p), jnp.where(done, rr, rr_new))

    x0 = jnp.zeros_like(b)
    x, *_ = jax.lax.fori_loop(0, iters, body, (x0, b, b, jnp.dot(b, b)))
    return x


def line_search(surrogate: Callable, kl: Callable, theta, full_step, max_kl: float, steps: int):
    """Backtracking: the first of theta + 0.5^k full_step (k = 0..steps-1) that improves the
    surrogate and keeps kl <= max_kl; theta itself if none does. Returns (theta, k or -1, kl)."""
    base = surrogate(theta)
    fracs = 0.5 ** jnp.arange(steps, dtype=jnp.float32)
    cands = theta[None] + fracs[:, None] * full_step[None]
    surr = jax.vmap(surrogate)(cands)
    kls = jax.vmap(kl)(cands)
    ok = (surr > base) & (kls <= max_kl) & jnp.isfinite(surr) & jnp.isfinite(kls)
    k = jnp.argmax(ok)
    found = jnp.any(ok)
    return (jnp.where(found, cands[k], theta), jnp.where(found, k, -1),
            jnp.where(found, kls[k], 0.0))


def gaussian_kl(mean0, log_std0, mean1, log_std1):
    """KL(N0 || N1) of diagonal Gaussians, summed over the last axis. tanh and the rescaling
    are invertible, so this is also the KL of the squashed action distributions."""
    var0, var1 = jnp.exp(2 * log_std0), jnp.exp(2 * log_std1)
    return jnp.sum(log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2 * var1) - 0.5, -1)


class OnPolicyAlgorithm:
    """Shared by PPO and TRPO: networks, acting, rollout preparation."""

    name = "on-policy"
    on_policy = True
    diagnostic_metrics: tuple[str, ...] = ()  # every logged metric is one the update uses

    def __init__(self, cfg: PPOConfig | TRPOConfig, obs_dim: int, act_low, act_high):
        self.cfg = cfg
        self.obs_dim = int(obs_dim)
        self.act_dim, self.bounds = action_bounds(act_low, act_high)
        self.actor_tx, self.value_tx = self._actor_optimizer(), adam(cfg.critic_lr)
        self.prepare = jax.jit(self._prepare)
        self.step = jax.jit(self._step)

    def init(self, key: jax.Array) -> OnPolicyState:
        k_actor, k_value, key = jax.random.split(key, 3)
        hidden = list(self.cfg.hidden_sizes)
        actor = nets.init_mlp(k_actor, [self.obs_dim, *hidden, 2 * self.act_dim])
        if self.cfg.actor_zero_mean:
            actor = nets.zero_mean_head(actor, self.act_dim)
        value = nets.init_mlp(k_value, [self.obs_dim, *hidden, 1])
        return OnPolicyState(actor=actor, value=value, actor_opt=self.actor_tx.init(actor),
                             value_opt=self.value_tx.init(value), step=jnp.zeros((), jnp.int32),
                             key=key)

    def _policy_kw(self):
        c = self.cfg
        return dict(activation=c.activation, log_std_min=c.log_std_min, log_std_max=c.log_std_max)

    def policy_actor(self, state):
        """The actor's parameters as a policy (the trainer's one accessor for them)."""
        return state.actor

    def act(self, actor_params, obs, key, deterministic: bool):
        kw = dict(bounds=self.bounds, **self._policy_kw())
        if deterministic:
            return nets.deterministic_action(actor_params, obs, **kw)
        return nets.sample_action(actor_params, obs, key, **kw)[0]

    def extra_policy_inputs(self) -> tuple[float, ...]:
        return ()

    def make_act_fn(self, deterministic: bool):
        def act(params, obs, key, counter):
            key = jax.random.fold_in(key, counter)
            return self.act(params, jnp.asarray(obs, jnp.float32), key, deterministic)
        return jax.jit(act)

    def make_sample_fn(self):
        """Jitted ``(params, obs, key, counter) -> (action, u, log_prob)`` for rollouts."""
        center, half = self.bounds

        def sample(params, obs, key, counter):
            key = jax.random.fold_in(key, counter)
            mean, log_std = nets.policy_apply(params, jnp.asarray(obs, jnp.float32),
                                              **self._policy_kw())
            u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
            logp = nets.tanh_gaussian_log_prob(u, mean, log_std, half)
            return nets.squash(u, center, half), u, logp
        return jax.jit(sample)

    def value_fn(self, value_params, obs):
        return nets.mlp(value_params, obs, self.cfg.activation)[..., 0]

    def log_prob(self, actor_params, obs, u):
        mean, log_std = nets.policy_apply(actor_params, obs, **self._policy_kw())
        return nets.tanh_gaussian_log_prob(u, mean, log_std, self.bounds[1]), mean, log_std

    def _prepare(self, state: OnPolicyState, ro: Rollout) -> Samples:
        ro = Rollout(*(jnp.asarray(x, jnp.float32) for x in ro))
        v = self.value_fn(state.value, ro.obs)
        v_next = self.value_fn(state.value, ro.next_obs)
        adv, ret = gae(ro.reward, v, v_next, ro.terminated, ro.done, self.cfg.gamma,
                       self.cfg.gae_lambda)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        return Samples(flat(ro.obs), flat(ro.u), flat(ro.logp), flat(adv), flat(ret))

    def _value_update(self, state: OnPolicyState, obs, ret):
        def loss(vp):
            return 0.5 * jnp.mean((self.value_fn(vp, obs) - ret) ** 2)
        value_loss, grads = jax.value_and_grad(loss)(state.value)
        updates, value_opt = self.value_tx.update(grads, state.value_opt, state.value)
        value = jax.tree_util.tree_map(jnp.add, state.value, updates)
        return state._replace(value=value, value_opt=value_opt), value_loss

    def updates_per_batch(self, batch_samples: int, minibatch: int) -> int:
        raise NotImplementedError

    def _actor_optimizer(self):
        raise NotImplementedError


def _normalise(adv):
    return (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)


class PPO(OnPolicyAlgorithm):
    name = "ppo"

    def _actor_optimizer(self):
        return adam(self.cfg.actor_lr)

    def updates_per_batch(self, batch_samples: int, minibatch: int) -> int:
        return self.cfg.ppo_epochs * math.ceil(batch_samples / minibatch)

    def clipped_surrogate(self, logp, logp_old, adv):
        """PPO's objective (to maximise): E[min(r A, clip(r, 1-eps, 1+eps) A)]."""
        eps = self.cfg.clip_ratio
        ratio = jnp.exp(logp - logp_old)
        return jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv))

    def _step(self, state: OnPolicyState, mb: Samples):
        cfg = self.cfg
        adv = _normalise(mb.adv)

        def actor_loss(actor):
            logp, mean, log_std = self.log_prob(actor, mb.obs, mb.u)
            entropy = jnp.mean(jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), -1))
            return -self.clipped_surrogate(logp, mb.logp, adv) - cfg.entropy_coef * entropy, (
                logp, entropy)

        (loss, (logp, entropy)), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
        updates, actor_opt = self.actor_tx.update(grads, state.actor_opt, state.actor)
        state = state._replace(actor=jax.tree_util.tree_map(jnp.add, state.actor, updates),
                               actor_opt=actor_opt)
        state, value_loss = self._value_update(state, mb.obs, mb.ret)
        ratio = jnp.exp(logp - mb.logp)
        metrics = {"actor_loss": loss, "value_loss": value_loss, "entropy": entropy,
                   "approx_kl": jnp.mean(mb.logp - logp),
                   "clip_fraction": jnp.mean((jnp.abs(ratio - 1) > cfg.clip_ratio).astype(jnp.float32))}
        return state._replace(step=state.step + 1), metrics


class TRPO(OnPolicyAlgorithm):
    name = "trpo"

    def _actor_optimizer(self):
        # Never applied (the natural-gradient step moves the actor); kept so that TRPO's state
        # has PPO's layout, as in checkpoints written before the per-family configs.
        return adam(1e-4)

    def updates_per_batch(self, batch_samples: int, minibatch: int) -> int:
        return 1

    def _step(self, state: OnPolicyState, batch: Samples):
        cfg = self.cfg
        adv = _normalise(batch.adv)
        theta, unravel = ravel_pytree(state.actor)
        mean0, log_std0 = jax.lax.stop_gradient(
            nets.policy_apply(state.actor, batch.obs, **self._policy_kw()))

        def surrogate(th):
            logp, _, _ = self.log_prob(unravel(th), batch.obs, batch.u)
            return jnp.mean(jnp.exp(logp - batch.logp) * adv)

        def mean_kl(th):
            mean1, log_std1 = nets.policy_apply(unravel(th), batch.obs, **self._policy_kw())
            return jnp.mean(gaussian_kl(mean0, log_std0, mean1, log_std1))

        g = jax.grad(surrogate)(theta)
        grad_kl = jax.grad(mean_kl)

        def fvp(v):  # Fisher-vector product: Hessian of the mean KL at theta, times v
            return jax.jvp(grad_kl, (theta,), (v,))[1] + cfg.cg_damping * v

        x = conjugate_gradient(fvp, g, cfg.cg_iters)
        full_step = jnp.sqrt(2.0 * cfg.max_kl / (jnp.dot(x, fvp(x)) + 1e-12)) * x
        new_theta, k, kl = line_search(surrogate, mean_kl, theta, full_step, cfg.max_kl,
                                       cfg.line_search_steps)
        surr_gain = surrogate(new_theta) - surrogate(theta)
        state = state._replace(actor=unravel(new_theta))

        def value_epoch(_, carry):
            s, _ = carry
            return self._value_update(s, batch.obs, batch.ret)

        state, value_loss = jax.lax.fori_loop(0, cfg.value_epochs, value_epoch,
                                              (state, jnp.zeros((), jnp.float32)))
        _, _, log_std = self.log_prob(state.actor, batch.obs, batch.u)
        metrics = {"actor_loss": -surr_gain, "value_loss": value_loss, "kl": kl,
                   "line_search_step": k.astype(jnp.float32),
                   "entropy": jnp.mean(jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), -1))}
        return state._replace(step=state.step + 1), metrics
