"""Mutation testing: do the tests fail when a formula, or the plumbing around it, is wrong?

    python tools/mutants.py [--module NAME ...] [--only ID ...] [--list] [--json FILE]
    python tools/mutants.py --unguarded REV     (changed functions no mutant touches)
    make mutants

Each mutant below is one named, plausible mistake (in the maths: a sign flip, a swapped
min/max, a dropped term, an off-by-one in the policy delay, y_q and y_z swapped, a wrong
discount; in the plumbing: an episode return that carries over, a truncation stored as a
termination, a checkpoint rotation that keeps the oldest files, a tampered file that loads, a
user's file removed by --overwrite, ...), written as an exact piece of source and its
replacement. For each
mutant the tool copies ``src/dsact`` into a scratch directory, applies the one change, and
runs that module's tests (``TESTS``) against the copy (``PYTHONPATH`` puts it ahead of the
installed package; checked before the first mutant). A mutant is **killed** when the tests
fail (or time out), **survives** when they pass. The unmutated tree must pass first.

Prints one line per mutant and a table per module (generated / killed / survived), and exits
1 if any mutant survives that ``EXPLAINED`` does not list as equivalent (a change that cannot
alter behaviour).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "dsact"
CACHE = Path(tempfile.gettempdir()) / "dsact-mutants-jax-cache"


@dataclass(frozen=True)
class Mutant:
    id: str
    module: str        # path under src/dsact
    old: str           # must occur exactly once in the module
    new: str
    what: str


def M(id, module, old, new, what):
    return Mutant(id, module, old, new, what)


DSAC = "algos/dsac.py"
BASE = "algos/base.py"
ADDONS = "algos/addons.py"
PROGRAM = "algos/program.py"
SAC = "algos/sac.py"
TD3 = "algos/td3.py"
ONP = "algos/onpolicy.py"
NETS = "networks.py"
REPLAY = "sampling/replay.py"
METRICS = "experiments/metrics.py"
EVAL = "evaluate.py"
SAMPLING = "sampling/vector.py"
ENVS = "envs/__init__.py"
SERIAL = "runs/serialization.py"
MIGRATE = "runs/migrate.py"
CKPT = "runs/checkpoint.py"
EVALLOG = "training/evaluation.py"
BASETRAIN = "training/base.py"
RUNFILES = "training/files.py"
HOOKS = "training/hooks.py"
COMPONENTS = "training/components.py"
RUNDIR = "runs/rundir.py"
OUTPUTS = "runs/outputs.py"
RUNTIME = "policy/runtime.py"
EXPORT = "policy/export.py"
ROBOT = "envs/robot.py"
CLASSICAL = "envs/classical.py"
DISCRETE = "algos/discrete.py"
RAY = "sampling/ray_samplers.py"
LIMITER = "sampling/rate_limiter.py"
POLICY = "policy/jax_policy.py"
LIFECYCLE = "training/lifecycle.py"
REALTIME = "experiments/realtime.py"
RESOLVE = "config/resolve.py"
PRESETS = "config/presets.py"
GUARD = "training/guard.py"
SUITE = "experiments/suite.py"
OFFPOLICY = "training/offpolicy.py"
REGISTRY = "registry.py"
CLI_SUITE = "cli/suite.py"
REPORT = "experiments/report.py"

_RING_SAMPLE = ("        idx = rng.integers(0, self.size, size=batch_size)\n"
                "        return {k: v[idx] for k, v in self._data.items()}")

MUTANTS = [
    # --- the DSAC family's update: targets ---------------------------------------------------
    M("dsac-argmax-target", DSAC, "i_bar = jnp.argmin(q_next, axis=0)",
      "i_bar = jnp.argmax(q_next, axis=0)", "the larger target critic builds the targets"),
    M("dsac-no-sample-clip", DSAC,
      "z_min = q_min + jnp.clip(noise, -cfg.target_sample_clip, cfg.target_sample_clip) * std_min",
      "z_min = q_min + noise * std_min", "the target sample's noise is not clipped"),
    M("dsac-yz-other-critic-std", DSAC, "std_min = jnp.take_along_axis(std_next, i_bar[None], axis=0)[0]",
      "std_min = std_next[0]", "y_z takes sigma from critic 1, not from the critic i_bar"),
    M("dsac-no-terminal", DSAC, "discount = cfg.gamma * (1.0 - terminated)",
      "discount = cfg.gamma", "terminal states bootstrap"),
    M("dsac-discount-squared", DSAC, "discount = cfg.gamma * (1.0 - terminated)",
      "discount = cfg.gamma ** 2 * (1.0 - terminated)", "wrong discount"),
    M("dsac-yq-entropy-sign", DSAC, "y_q = reward + discount * (q_min - alpha * next_logp)",
      "y_q = reward + discount * (q_min + alpha * next_logp)", "y_q: entropy bonus sign flipped"),
    M("dsac-yq-no-entropy", DSAC, "y_q = reward + discount * (q_min - alpha * next_logp)",
      "y_q = reward + discount * q_min", "y_q: entropy bonus dropped"),
    M("dsac-yz-is-yq", DSAC, "y_z = reward + discount * (z_min - alpha * next_logp)",
      "y_z = reward + discount * (q_min - alpha * next_logp)", "y_z without the sampled return"),
    M("dsac-yz-entropy-sign", DSAC, "y_z = reward + discount * (z_min - alpha * next_logp)",
      "y_z = reward + discount * (z_min + alpha * next_logp)", "y_z: entropy bonus sign flipped"),
    M("dsac-no-reward", DSAC, "y_q = reward + discount * (q_min - alpha * next_logp)",
      "y_q = discount * (q_min - alpha * next_logp)", "y_q: reward dropped"),
    M("dsac-target-online-actor", DSAC, "            state.actor_target, batch.next_obs, k_act,",
      "            state.actor, batch.next_obs, k_act,", "a' from the online actor, not the target"),
    M("dsac-target-online-critic", DSAC,
      "            state.critic_target, batch.next_obs, next_act, self.cfg.activation,",
      "            state.critic, batch.next_obs, next_act, self.cfg.activation,",
      "targets from the online critics"),
    M("dsac-target-alpha-log", DSAC,
      "        return self.soft_targets(q_next, std_next, next_logp, batch.reward, batch.terminated,\n"
      "                                 jnp.exp(state.log_alpha), noise)",
      "        return self.soft_targets(q_next, std_next, next_logp, batch.reward, batch.terminated,\n"
      "                                 state.log_alpha, noise)", "targets use log alpha as alpha"),
    # --- moving averages, bound and weight ---------------------------------------------------
    M("dsac-tau-swapped", DSAC,
      "m = jnp.where(first, batch_mean, tau * batch_mean + (1 - tau) * state.sigma_mean)",
      "m = jnp.where(first, batch_mean, (1 - tau) * batch_mean + tau * state.sigma_mean)",
      "moving average of E[sigma] with tau and 1 - tau swapped"),
    M("dsac-tau-swapped-sq", DSAC,
      "m2 = jnp.where(first, batch_sq, tau * batch_sq + (1 - tau) * state.sigma_sq_mean)",
      "m2 = jnp.where(first, batch_sq, (1 - tau) * batch_sq + tau * state.sigma_sq_mean)",
      "moving average of E[sigma^2] with tau and 1 - tau swapped"),
    M("dsac-first-batch-off", DSAC, "first = state.step == 0", "first = state.step == 1",
      "the averages do not start from the first batch"),
    M("dsac-sq-of-mean", DSAC, "batch_sq = jnp.mean(sigma**2, axis=-1)",
      "batch_sq = jnp.mean(sigma, axis=-1) ** 2", "E[sigma]^2 in place of E[sigma^2]"),
    M("dsac-bound-from-sq", DSAC, "b = cfg.xi * sigma_mean  #", "b = cfg.xi * sigma_sq_mean  #",
      "b from E[sigma^2]"),
    M("dsac-omega-official-in-paper", DSAC,
      'omega = sigma_sq_mean if cfg.critic_loss == "paper" else sigma_mean**2',
      "omega = sigma_mean**2", "the paper's omega replaced by the official m^2"),
    M("dsac-omega-paper-in-official", DSAC,
      'omega = sigma_sq_mean if cfg.critic_loss == "paper" else sigma_mean**2',
      "omega = sigma_sq_mean", "the official omega replaced by the paper's"),
    M("dsac-no-eps-omega", DSAC, "return b, omega + cfg.epsilon_omega", "return b, omega",
      "eps_omega dropped"),
    M("dsac-v1-adaptive-bound", DSAC,
      "return jnp.full_like(sigma_mean, cfg.fixed_bound), jnp.ones_like(sigma_mean)",
      "return cfg.xi * sigma_mean, jnp.ones_like(sigma_mean)",
      "without the adjustment, the bound still adapts"),
    M("dsac-v1-weighted", DSAC,
      "return jnp.full_like(sigma_mean, cfg.fixed_bound), jnp.ones_like(sigma_mean)",
      "return jnp.full_like(sigma_mean, cfg.fixed_bound), sigma_sq_mean + 0.1",
      "without the adjustment, the gradient is still weighted"),
    # --- critic surrogate --------------------------------------------------------------------
    M("dsac-evs-swapped", DSAC, "y_mean = y_q if cfg.expected_value_substitution else y_z",
      "y_mean = y_z if cfg.expected_value_substitution else y_q", "y_q and y_z swapped in the mean term"),
    M("dsac-no-clip", DSAC, "clipped = jnp.clip(y_z, q_d - b, q_d + b)", "clipped = y_z",
      "the sampled return is not clipped"),
    M("dsac-clip-yq", DSAC, "clipped = jnp.clip(y_z, q_d - b, q_d + b)",
      "clipped = jnp.clip(y_q, q_d - b, q_d + b)", "the variance term clips y_q"),
    M("dsac-mean-sign", DSAC, "mean_coef = -(y_mean - q_d) / (s_d**2 + eps)",
      "mean_coef = (y_mean - q_d) / (s_d**2 + eps)", "mean gradient sign flipped"),
    M("dsac-mean-no-eps", DSAC, "mean_coef = -(y_mean - q_d) / (s_d**2 + eps)",
      "mean_coef = -(y_mean - q_d) / s_d**2", "epsilon dropped from the mean term"),
    M("dsac-mean-sigma-power", DSAC, "mean_coef = -(y_mean - q_d) / (s_d**2 + eps)",
      "mean_coef = -(y_mean - q_d) / (s_d + eps)", "sigma instead of sigma^2 in the mean term"),
    M("dsac-var-sign", DSAC, "var_coef = -((clipped - q_d) ** 2 - s_d**2) / (s_d**3 + eps)",
      "var_coef = ((clipped - q_d) ** 2 - s_d**2) / (s_d**3 + eps)", "variance gradient sign flipped"),
    M("dsac-var-plus", DSAC, "var_coef = -((clipped - q_d) ** 2 - s_d**2) / (s_d**3 + eps)",
      "var_coef = -((clipped - q_d) ** 2 + s_d**2) / (s_d**3 + eps)", "variance term: + sigma^2"),
    M("dsac-var-power", DSAC, "var_coef = -((clipped - q_d) ** 2 - s_d**2) / (s_d**3 + eps)",
      "var_coef = -((clipped - q_d) ** 2 - s_d**2) / (s_d**2 + eps)", "sigma^2 for sigma^3"),
    M("dsac-eps-always", DSAC, "eps = cfg.epsilon if cfg.variance_adjustment else 0.0",
      "eps = cfg.epsilon", "DSACv1 gets the epsilon too"),
    M("dsac-eps-never", DSAC, "eps = cfg.epsilon if cfg.variance_adjustment else 0.0",
      "eps = 0.0", "DSAC-T loses the epsilon"),
    M("dsac-no-weight", DSAC, "return jnp.sum(weight[:, 0] * jnp.mean(per_sample, axis=-1))",
      "return jnp.sum(jnp.mean(per_sample, axis=-1))", "the weight omega dropped"),
    M("dsac-2025-ratio-clip", DSAC,
      "ratio = jnp.clip(sg(weight - cfg.epsilon_omega) / (s_d**2 + cfg.epsilon), 0.1, 10.0)",
      "ratio = jnp.clip(sg(weight - cfg.epsilon_omega) / (s_d**2 + cfg.epsilon), 0.01, 100.0)",
      "official-2025: wrong clamp of the ratio weight"),
    M("dsac-2025-var-sign", DSAC,
      "var_coef = (s_d**2 - huber(q_d - clipped, delta)) / (s_d + cfg.epsilon)",
      "var_coef = (huber(q_d - clipped, delta) - s_d**2) / (s_d + cfg.epsilon)",
      "official-2025: variance term sign flipped"),
    M("dsac-huber-quadratic", DSAC, "return jnp.where(a < delta, 0.5 * x**2, delta * (a - 0.5 * delta))",
      "return 0.5 * x**2", "Huber loss without its linear part"),
    # --- actor, temperature, targets, delay --------------------------------------------------
    M("dsac-actor-max", DSAC, "q_min = jnp.min(q, axis=0)  # the twin minimum",
      "q_min = jnp.max(q, axis=0)", "the actor maximises max(Q1, Q2)"),
    M("dsac-actor-first-critic", DSAC, "q_min = jnp.min(q, axis=0)  # the twin minimum",
      "q_min = q[0]", "the actor sees critic 1 only"),
    M("dsac-actor-second-critic", DSAC, "q_min = jnp.min(q, axis=0)  # the twin minimum",
      "q_min = q[-1]", "the actor sees critic 2 only"),
    M("dsac-actor-sign", DSAC, "return jnp.mean(alpha * logp - q_min) + smooth, (logp, running)",
      "return jnp.mean(alpha * logp + q_min) + smooth, (logp, running)", "the actor minimises Q"),
    M("dsac-actor-no-alpha", DSAC, "return jnp.mean(alpha * logp - q_min) + smooth, (logp, running)",
      "return jnp.mean(logp - q_min) + smooth, (logp, running)", "the actor's entropy term without alpha"),
    M("dsac-actor-entropy-sign", DSAC, "return jnp.mean(alpha * logp - q_min) + smooth, (logp, running)",
      "return jnp.mean(-alpha * logp - q_min) + smooth, (logp, running)", "the actor minimises entropy"),
    M("dsac-risk-sign", DSAC, "q = q - cfg.risk_lambda * sigma",
      "q = q + cfg.risk_lambda * sigma", "the risk-sensitive actor seeks spread"),
    M("dsac-caps-dropped", DSAC, "return jnp.mean(alpha * logp - q_min) + smooth, (logp, running)",
      "return jnp.mean(alpha * logp - q_min), (logp, running)", "the CAPS terms do not reach the loss"),
    M("caps-temporal-same-state", ADDONS, "total = total + cfg.caps_temporal * dist(mean_action(next_obs))",
      "total = total + cfg.caps_temporal * dist(mean_action(obs))", "CAPS's temporal term compares s with itself"),
    M("caps-spatial-unscaled-noise", ADDONS, "noise = cfg.caps_sigma * jax.random.normal(",
      "noise = jax.random.normal(", "CAPS's spatial noise ignores caps_sigma"),
    M("dsac-alpha-sign", DSAC, "alpha_grad = -jnp.mean(logp + self.target_entropy)",
      "alpha_grad = jnp.mean(logp + self.target_entropy)", "temperature gradient sign flipped"),
    M("dsac-alpha-target-sign", DSAC, "alpha_grad = -jnp.mean(logp + self.target_entropy)",
      "alpha_grad = -jnp.mean(logp - self.target_entropy)", "target entropy with the wrong sign"),
    M("dsac-target-entropy", DSAC, "-float(self.act_dim) if cfg.target_entropy is None",
      "-0.5 * float(self.act_dim) if cfg.target_entropy is None", "target entropy -dim(A)/2"),
    M("dsac-actor-alpha-log", DSAC,
      "        cfg = self.cfg\n        alpha = jnp.exp(state.log_alpha)\n\n        def actor_loss(actor):",
      "        cfg = self.cfg\n        alpha = state.log_alpha\n\n        def actor_loss(actor):",
      "the actor uses log alpha as alpha"),
    M("dsac-init-log-alpha", DSAC, "log_alpha = jnp.asarray(cfg.init_log_alpha, jnp.float32)",
      "log_alpha = jnp.asarray(0.0, jnp.float32)", "init_log_alpha ignored"),
    M("dsac-update-order-swapped", DSAC,
      "actor_critic = critic if cfg.sequential_updates else state.critic",
      "actor_critic = state.critic if cfg.sequential_updates else critic",
      "the update-order switch does the opposite"),
    M("dsac-polyak-old-critic", DSAC, "polyak(cfg.tau, state.critic_target, critic)),",
      "polyak(cfg.tau, state.critic_target, state.critic)),",
      "critic targets follow the critics from before the step"),
    M("dsac-polyak-old-actor", DSAC, "lambda: (polyak(cfg.tau, state.actor_target, actor),",
      "lambda: (polyak(cfg.tau, state.actor_target, state.actor),",
      "the actor target follows the actor from before the step"),
    M("dsac-targets-every-step", DSAC,
      "        actor_target, critic_target = self.branch(\n            do_actor,",
      "        actor_target, critic_target = self.branch(\n            True,",
      "targets updated on every iteration, not with the delayed actor"),
    M("polyak-swapped", BASE, "lambda t, p: (1.0 - tau) * t + tau * p",
      "lambda t, p: tau * t + (1.0 - tau) * p", "Polyak with tau and 1 - tau swapped"),
    M("delay-off-by-one", PROGRAM, "due = state.step % self.cfg.policy_delay == 0",
      "due = state.step % self.cfg.policy_delay == 1", "policy delay: actor on the odd steps"),
    M("delay-phase-off-by-one", PROGRAM, "return phase % self.cfg.policy_delay == 0",
      "return phase % self.cfg.policy_delay == 1", "policy delay (host phase) off by one"),
    M("phase-programs-swapped", PROGRAM, "stand_in = -(-warmup // delay) * delay if slot[1] else (1 if delay > 1 else 0)",
      "stand_in = (1 if delay > 1 else 0) if slot[1] else -(-warmup // delay) * delay",
      "the phases due an actor step run the program without it, and the others with it"),
    M("actor-warmup-ignored", PROGRAM, "return due & (state.step >= warmup) if warmup else due",
      "return due", "the traced update steps the actor during its warm-up"),
    M("actor-warmup-phase-ignored", PROGRAM,
      "return phase % self.cfg.policy_delay == 0 and phase >= warmup",
      "return phase % self.cfg.policy_delay == 0", "the trainer's phased update steps the actor during its warm-up"),
    M("actor-warmup-stand-in-first", PROGRAM, "stand_in = -(-warmup // delay) * delay if slot[1]",
      "stand_in = 0 if slot[1]", "the program for the due phases is traced at phase 0, inside the warm-up"),
    M("adam-betas", BASE, "def adam(lr: float, b1: float = 0.9)", "def adam(lr: float, b1: float = 0.5)",
      "Adam's beta1 not the paper's"),
    M("host-act-no-clip", BASE, "log_std = np.clip(log_std, c.log_std_min, c.log_std_max)",
      "log_std = log_std", "host acting without the log_std clamp"),
    M("host-act-noise-scale", BASE, "u = mean + np.exp(log_std) * rng.standard_normal",
      "u = mean + np.exp(2 * log_std) * rng.standard_normal", "host acting: variance as std"),
    # --- SAC / RAC-SAC -------------------------------------------------------------------------
    M("sac-target-max", SAC, "            return jnp.min(q, axis=0)\n",
      "            return jnp.max(q, axis=0)\n", "SAC: max of the twins"),
    M("rac-plus-std", SAC, "return jnp.mean(q, axis=0) - beta * jnp.std(q, axis=0)",
      "return jnp.mean(q, axis=0) + beta * jnp.std(q, axis=0)", "RAC: mean + beta std"),
    M("sac-entropy-sign", SAC, "soft = self.aggregate(q_next, beta) - jnp.exp(state.log_alpha) * next_logp",
      "soft = self.aggregate(q_next, beta) + jnp.exp(state.log_alpha) * next_logp",
      "SAC target: entropy sign"),
    M("sac-no-terminal", SAC, "batch.reward + self.cfg.gamma * (1.0 - batch.terminated) * soft",
      "batch.reward + self.cfg.gamma * soft", "SAC: terminal states bootstrap"),
    M("sac-alpha-sign", SAC, "alpha_grad = -jnp.mean(logp + self.target_entropy)  #",
      "alpha_grad = jnp.mean(logp + self.target_entropy)  #", "SAC: temperature gradient sign"),
    M("sac-actor-sign", SAC, "return jnp.mean(alpha * logp - self.aggregate(q, beta)) + smooth, (logp, running)",
      "return jnp.mean(alpha * logp + self.aggregate(q, beta)) + smooth, (logp, running)", "SAC actor minimises Q"),
    M("sac-polyak-target", SAC, "critic_target=(polyak(cfg.tau, state.critic_target, state.critic)",
      "critic_target=(state.critic", "SAC: hard target copy"),
    M("rac-beta-not-input", SAC, "return obs if beta is None else jnp.concatenate([obs, beta[:, None]], axis=-1)",
      "return obs if beta is None else jnp.concatenate([obs, 0.0 * beta[:, None]], axis=-1)",
      "RAC: beta not fed to the networks"),
    # --- TD3 / DDPG ----------------------------------------------------------------------------
    M("td3-target-max", TD3, "* jnp.min(q_next, axis=0)", "* jnp.max(q_next, axis=0)",
      "TD3: max of the twins"),
    M("td3-no-noise-clip", TD3,
      "eps = jnp.clip(cfg.target_noise * jax.random.normal(key, a.shape),\n"
      "                       -cfg.target_noise_clip, cfg.target_noise_clip) * self.bounds[1]",
      "eps = cfg.target_noise * jax.random.normal(key, a.shape) * self.bounds[1]",
      "TD3: smoothing noise not clipped"),
    M("td3-no-box-clip", TD3, "        return jnp.clip(a + eps, self.low, self.high)",
      "        return a + eps", "TD3: smoothed target action leaves the box"),
    M("td3-actor-sign", TD3, "            return -jnp.mean(q) + smooth",
      "            return jnp.mean(q) + smooth", "TD3 actor minimises Q"),
    M("td3-no-terminal", TD3, "y = batch.reward + self.cfg.gamma * (1.0 - batch.terminated) *",
      "y = batch.reward + self.cfg.gamma *", "TD3: terminal states bootstrap"),
    M("td3-exploration-scale", TD3,
      "noise = self.cfg.exploration_noise * self.bounds[1] * jax.random.normal(key, a.shape)",
      "noise = self.cfg.exploration_noise * jax.random.normal(key, a.shape)",
      "TD3: exploration noise not scaled to the half-range"),
    # --- on-policy -----------------------------------------------------------------------------
    M("gae-no-lambda", ONP, "adv = d + gamma * lam * (1.0 - dn) * carry",
      "adv = d + gamma * (1.0 - dn) * carry", "GAE without lambda"),
    M("gae-through-done", ONP, "adv = d + gamma * lam * (1.0 - dn) * carry",
      "adv = d + gamma * lam * carry", "GAE crosses episode ends"),
    M("gae-delta-no-terminal", ONP, "delta = reward + gamma * (1.0 - terminated) * next_value - value",
      "delta = reward + gamma * next_value - value", "TD residual bootstraps terminal states"),
    M("ppo-clip-max", ONP, "return jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv))",
      "return jnp.mean(jnp.maximum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv))",
      "PPO: max instead of min (no pessimism)"),
    M("cg-sign", ONP, "x, r = x + alpha * p, r - alpha * ap", "x, r = x - alpha * p, r - alpha * ap",
      "conjugate gradient steps the wrong way"),
    M("line-search-no-kl", ONP, "ok = (surr > base) & (kls <= max_kl) &",
      "ok = (surr > base) &", "line search ignores the KL bound"),
    M("kl-formula", ONP, "(var0 + (mean0 - mean1) ** 2) / (2 * var1) - 0.5",
      "(var0 + (mean0 - mean1) ** 2) / var1 - 0.5", "Gaussian KL without the 1/2"),
    # --- networks --------------------------------------------------------------------------------
    M("nets-sigma-exp", NETS, "return out[..., 0], jax.nn.softplus(out[..., 1])",
      "return out[..., 0], jnp.exp(out[..., 1])", "sigma = exp(raw), not softplus"),
    M("nets-tanh-jacobian-sign", NETS,
      "return jnp.sum(gauss - log_one_minus_tanh_sq(u) - jnp.log(half_range), axis=-1)",
      "return jnp.sum(gauss + log_one_minus_tanh_sq(u) - jnp.log(half_range), axis=-1)",
      "tanh Jacobian sign"),
    M("nets-no-scale-jacobian", NETS,
      "return jnp.sum(gauss - log_one_minus_tanh_sq(u) - jnp.log(half_range), axis=-1)",
      "return jnp.sum(gauss - log_one_minus_tanh_sq(u), axis=-1)", "rescaling Jacobian dropped"),
    M("nets-gauss-no-logstd", NETS, "gauss = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)",
      "gauss = -0.5 * z**2 - 0.5 * math.log(2 * math.pi)", "Gaussian log-density without log std"),
    M("nets-init-draw-cut-wrong", NETS, "return jnp.asarray(np.asarray(flat)[:n].reshape(shape))",
      "return jnp.asarray(np.asarray(flat)[-n:].reshape(shape))",
      "the bucketed initial draw is not jax.random.uniform's for the shape"),
    M("guard-one-bad-weight-passes", GUARD, "return all(np.isfinite(x).all() for x in",
      "return all(np.isfinite(x).any() for x in", "one non-finite weight does not stop a run"),
    M("nets-squash-no-center", NETS, "return center + half_range * jnp.tanh(u)",
      "return half_range * jnp.tanh(u)", "asymmetric bounds lose their centre"),
    M("nets-log-std-unclamped", NETS, "    log_std = jnp.clip(log_std, log_std_min, log_std_max)\n    return (mean",
      "    return (mean", "log_std not clamped"),
    M("nets-tanh-identity", NETS, "return 2.0 * (_LOG_2 - u - jax.nn.softplus(-2.0 * u))",
      "return 2.0 * (_LOG_2 - u - jax.nn.softplus(2.0 * u))", "log(1 - tanh^2) wrong"),
    M("nets-init-bound", NETS, "bound = 1.0 / math.sqrt(n_in)", "bound = 1.0 / n_in",
      "initialisation not torch's"),
    M("nets-host-activation", NETS, "act = runtime.ACTIVATIONS[activation]",
      'act = runtime.ACTIVATIONS["relu"]', "host acting with another activation than training"),
    # --- replay ------------------------------------------------------------------------------------
    M("replay-sample-unfilled", REPLAY, _RING_SAMPLE, _RING_SAMPLE.replace("self.size,", "self.size + 1,"),
      "samples an unfilled slot"),
    M("replay-never-newest", REPLAY, _RING_SAMPLE,
      _RING_SAMPLE.replace("self.size,", "max(1, self.size - 1),"), "never samples the newest slot"),
    M("replay-wrap-off-by-one", REPLAY, "idx = (self.pos + np.arange(n)) % self.capacity",
      "idx = (self.pos + np.arange(n)) % max(1, self.capacity - 1)", "ring wraps one slot early"),
    M("replay-pos", REPLAY, "self.pos = int((self.pos + n) % self.capacity)",
      "self.pos = int((self.pos + n - 1) % self.capacity)", "write position off by one"),
    M("replay-size", REPLAY, "self.size = int(min(self.capacity, self.size + n))",
      "self.size = int(min(self.capacity, self.size + n + 1))", "size counts one too many"),
    # --- metrics -------------------------------------------------------------------------------------
    M("metrics-window", METRICS, "return np.flatnonzero(it > (1.0 - frac) * iterations)",
      "return np.flatnonzero(it >= (1.0 - 2 * frac) * iterations)", "final window 20%"),
    M("metrics-final-mean", METRICS, 'return float(np.max(np.asarray(progress["eval_return_mean"])[idx]))',
      'return float(np.mean(np.asarray(progress["eval_return_mean"])[idx]))',
      "average final return: mean, not max"),
    M("metrics-bias-nan", METRICS, "vals = vals[np.isfinite(vals)]", "vals = vals",
      "final bias: NaN rows not skipped"),
    M("metrics-cost-with-eval", METRICS,
      'train = np.asarray(progress["wall_s"]) - np.asarray(progress.get("eval_s", np.zeros(it.size)))',
      'train = np.asarray(progress["wall_s"])', "cost includes evaluation time"),
    M("metrics-cost-scale", METRICS, "return float((train[-1] - train[0]) / (it[-1] - it[0]) * 1000.0)",
      "return float((train[-1] - train[0]) / (it[-1] - it[0]) * 100.0)", "cost per 100, not 1000"),
    M("metrics-std-ddof", METRICS, "return mean, t * curves.std(axis=0, ddof=1) / math.sqrt(n)",
      "return mean, t * curves.std(axis=0) / math.sqrt(n)", "confidence band with ddof 0"),
    M("metrics-iqm-range", METRICS, "lo, hi = int(math.floor(0.25 * n)), int(math.ceil(0.75 * n))",
      "lo, hi = 0, n", "IQM is the plain mean"),
    M("metrics-ci-percentiles", METRICS,
      "return float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))",
      "return float(np.percentile(boots, 5)), float(np.percentile(boots, 95))", "90% interval"),
    M("metrics-aligned-union", METRICS, "        common &= set(r.progress[\"iteration\"])",
      "        common |= set(r.progress[\"iteration\"])", "curves aligned on the union"),
    M("eval-soft-return-k0", EVAL, "out[t] = acc + alpha * logps[t]  # remove the k = 0 entropy term",
      "out[t] = acc", "soft value keeps the k = 0 entropy term"),
    M("eval-bias-first", EVAL, "diffs.append(np.asarray(q, np.float64)[:first] - true[:first])",
      "diffs.append(np.asarray(q, np.float64) - true)", "bias over all states, not the first 200"),
    # === the plumbing ==============================================================================
    # --- sampling: episode returns, counters, terminated vs truncated --------------------------------
    M("sampling-return-carries-over", SAMPLING, "                self._ep_return[i] = 0.0",
      "                pass", "a finished episode's return carries into the next one"),
    M("sampling-return-scaled", SAMPLING, "self._ep_return += reward",
      "self._ep_return += reward * self.reward_scale", "logged training returns are scaled"),
    M("sampling-truncated-terminates", SAMPLING,
      'out["terminated"].append(np.asarray(terminated, np.float32))',
      'out["terminated"].append(np.asarray(done, np.float32))', "a time-limit cut stored as a termination"),
    M("sampling-next-is-reset", SAMPLING, 'stored_next[i] = info["final_obs"][i]', "pass",
      "the reset observation stored as the episode's last next_obs"),
    M("sampling-env-steps", SAMPLING, "self.env_steps += self.num_envs", "self.env_steps += 1",
      "env steps counted per step of all envs, not per env"),
    M("sampling-restart-keeps-return", SAMPLING, "        self._ep_return[:] = 0.0", "        pass",
      "a restart keeps the interrupted episodes' partial returns"),
    M("sampling-reward-unscaled", SAMPLING,
      'out["reward"].append((reward * self.reward_scale).astype(np.float32))',
      'out["reward"].append(reward.astype(np.float32))', "the reward scale is not applied"),
    M("sampling-checkpoint-drops-returns", SAMPLING, '"finished_returns": list(self._finished)}',
      '"finished_returns": []}', "a checkpoint loses the finished, unlogged returns"),
    # --- env wrappers -----------------------------------------------------------------------------
    M("envs-repeat-no-early-stop", ENVS, "            if terminated or truncated:\n                break",
      "            if False:\n                break", "action repeat steps past the episode's end"),
    M("envs-repeat-last-reward", ENVS, "total += float(reward)", "total = float(reward)",
      "action repeat returns the last frame's reward only"),
    M("envs-early-end-no-reset", ENVS, "        self._since = 0\n        return self.env.reset(**kwargs)",
      "        return self.env.reset(**kwargs)", "the no-reward count survives a reset"),
    M("envs-early-end-zero-reward", ENVS, "self._since = 0 if reward > 0 else self._since + 1",
      "self._since = 0 if reward >= 0 else self._since + 1", "a zero reward restarts the count"),
    M("envs-stack-newest-first", ENVS, "self._stack = self._stack[1:] + [self._image(obs)]",
      "self._stack = [self._image(obs)] + self._stack[:-1]", "frames stacked newest first"),
    M("envs-bounds-not-clipped", ENVS, "lambda a: np.clip(a, lo, hi), box)", "lambda a: a, box)",
      "actions outside the declared bounds reach the wrapped env"),
    M("envs-eval-stats-updating", ENVS, "ev.update_running_mean = False",
      "ev.update_running_mean = True", "evaluation updates the observation statistics"),
    M("envs-eval-stats-own", ENVS, "ev.obs_rms = train.obs_rms  # shared, and updated by the training env only",
      "pass", "evaluation normalises with statistics of its own"),
    # --- the frame-once replay buffer at its boundaries ---------------------------------------------
    M("frames-boundary-linked", REPLAY, "apart[:-s] = ~np.all((next_obs[:-s] == obs[s:]).reshape(n - s, -1), axis=1)",
      "apart[:-s] = False", "an episode end's next frame taken from the reset that follows"),
    M("frames-tail-kept", REPLAY, "            self._release(self._tail[linked])", "            pass",
      "the newest step's pooled frame kept when the next chunk links it"),
    M("frames-stride", REPLAY, "succ = np.where(apart, 0, (idx + self.stride) % self.capacity)",
      "succ = np.where(apart, 0, (idx + 1) % self.capacity)", "next frame of another env (stride 1)"),
    M("frames-checkpoint-tail", REPLAY, 'self._tail = np.asarray(state["frames/tail"], np.int64)',
      'self._tail = np.zeros(0, np.int64)', "a resumed buffer forgets its newest step"),
    # --- files: the two formats' integrity checks, atomic writes --------------------------------------
    M("serial-v2-checksum", SERIAL, "    if f.read(32) != digest.digest():", "    if False:",
      "a tampered file of the current format loads"),
    M("serial-v1-checksum", MIGRATE,
      'if not isinstance(payload, bytes) or hashlib.sha256(payload).hexdigest() != outer.get("sha256"):',
      "if not isinstance(payload, bytes):", "a tampered file of the older format loads"),
    M("serial-v2-length", SERIAL, "    if size != expected:", "    if size < expected:",
      "trailing bytes after a file are accepted"),
    M("serial-atomic-leaves-temp", SERIAL, "        try:\n            os.unlink(tmp)",
      "        try:\n            pass", "a failed atomic write leaves its temporary file"),
    M("serial-dtype-allowed", SERIAL, "            if dtype not in _ALLOWED_DTYPES:\n                raise FileFormatError(f\"{path}: array {name!r} has disallowed dtype {dtype!r}\")\n            shape = tuple(int(s) for s in shape)",
      "            shape = tuple(int(s) for s in shape)", "an object dtype in a file is accepted"),
    # --- checkpoints and the best policy across a resume ----------------------------------------------
    M("ckpt-rotation-keeps-oldest", CKPT, "for old in list_checkpoints(trainer.run_dir)[:-keep]:",
      "for old in list_checkpoints(trainer.run_dir)[keep:]:", "rotation deletes the newest, keeps the oldest"),
    M("best-not-restored", EVALLOG,
      '        self.best_return = -np.inf if meta["best_return"] is None else float(meta["best_return"])',
      "        self.best_return = -np.inf", "a resumed run overwrites policy_best with a worse policy"),
    M("best-always-saved", EVALLOG, 'if row["eval_return_mean"] > self.best_return:', "if True:",
      "every evaluation replaces policy_best"),
    M("eval-train-return-max", EVALLOG,
      'tail = {"train_return_mean": float(np.mean(train_returns)) if train_returns else math.nan,',
      'tail = {"train_return_mean": float(np.max(train_returns)) if train_returns else math.nan,',
      "the logged training return is the best episode's"),
    M("eval-history-not-restored", EVALLOG, '        self.history = list(meta["history"])',
      "        self.history = []", "a resumed run's progress.csv loses the rows before the checkpoint"),
    M("base-pending-kept", HOOKS, "            run.pending_metrics = []\n", "",
      "the logged training metrics average over the whole run"),
    M("warmup-below-batch", COMPONENTS,
      "need = (max(rc.warmup, rc.batch_size) if random_warmup else rc.batch_size) - held",
      "need = (rc.warmup if random_warmup else rc.batch_size) - held",
      "a warm-up smaller than one minibatch"),
    # --- run directories, outputs -------------------------------------------------------------------
    M("rundir-foreign-files", RUNDIR, "foreign = [name for name in existing if name not in RUN_ENTRIES]",
      "foreign = []", "--overwrite removes a user's files in a run folder"),
    M("rundir-no-marker", RUNDIR, "if existing and RUN_MARKER not in existing:", "if False:",
      "a folder of a user's files is taken for a run"),
    M("rundir-no-lock", RUNDIR, "fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)", "pass",
      "two runs share one directory"),
    M("outputs-input-overwritten", OUTPUTS, "        if same_file(path, src):", "        if False:",
      "an export may replace its own input"),
    M("outputs-suffix", OUTPUTS, "    if suffixes and path.suffix.lower() not in suffixes:", "    if False:",
      "an output's extension may contradict its format"),
    # --- the deployment runtime and export ------------------------------------------------------------
    M("runtime-nan-accepted", RUNTIME, "    if not np.isfinite(obs).all():\n        raise ObservationError(non_finite_message(obs))\n",
      "", "the numpy runtime acts on NaN observations"),
    M("runtime-half-range", RUNTIME, "self.center, self.half = (high + low) / 2, (high - low) / 2",
      "self.center, self.half = (high + low) / 2, (high - low)", "actions scaled to twice the range"),
    M("runtime-gelu-scale", RUNTIME, "return 0.5 * x * (1.0 + erf(x * (1.0 / math.sqrt(2.0))))",
      "return 0.5 * x * (1.0 + erf(x))", "GELU without the 1/sqrt(2)"),
    M("runtime-log-std-half", RUNTIME, "a = self.center + self.half * np.tanh(out[:, :self.act_dim])",
      "a = self.center + self.half * np.tanh(out[:, -self.act_dim:])", "acts on the log-std half"),
    M("export-extra-not-folded", EXPORT, "layers[0] = (w[:d], (b + extra @ w[d:]).astype(np.float32))",
      "layers[0] = (w[:d], b.astype(np.float32))", "RAC-SAC's acting beta dropped at export"),
    M("export-onnx-gelu-half", EXPORT, 'self.const(f"half{tag}", np.float32(0.5))', 'self.const(f"half{tag}", np.float32(1.0))',
      "ONNX GELU without its 1/2"),
    # --- Ray samplers: the local sampler's order and counters ----------------------------------------
    M("ray-shares-swapped", RAY, "shares = [tape[:, i * m:(i + 1) * m] for i in range(self.n)]",
      "shares = [tape[:, (self.n - 1 - i) * m:(self.n - i) * m] for i in range(self.n)]",
      "a sampler acts with another sampler's random numbers"),
    M("ray-results-arrival-order", RAY, "            results[i] = ray.get(ready[0])",
      "            results[sum(r is not None for r in results)] = ray.get(ready[0])",
      "transitions in the order the samplers finished"),
    M("ray-sampler-major", RAY, "[p[k].reshape(steps_per_env, m, *p[k].shape[1:]) for p in parts], axis=1",
      "[p[k].reshape(steps_per_env, m, *p[k].shape[1:]) for p in parts], axis=0",
      "rows sampler-major instead of step-major"),
    M("ray-env-steps", RAY, "self.env_steps += steps_per_env * self.num_envs",
      "self.env_steps += steps_per_env * self.per_sampler", "env steps of one sampler only"),
    # --- SimBa's residual critic ----------------------------------------------------------------------
    M("residual-no-skip", NETS, "        h = h + inner @ block[\"w2\"] + block[\"b2\"]",
      "        h = inner @ block[\"w2\"] + block[\"b2\"]", "residual blocks without their skip"),
    M("residual-no-final-norm", NETS,
      "    h = layer_norm(h, params[-2][\"ln_scale\"], params[-2][\"ln_bias\"])\n",
      "", "the final LayerNorm dropped"),
    M("residual-no-block-norm", NETS,
      "inner = act(layer_norm(h, block[\"ln_scale\"], block[\"ln_bias\"]) @ block[\"w1\"] + block[\"b1\"])",
      "inner = act(h @ block[\"w1\"] + block[\"b1\"])", "the blocks without their LayerNorm"),
    # --- the rate limiter and the asynchronous samplers ----------------------------------------------
    M("limiter-in-flight-ignored", LIMITER,
      "return -self._gap(self.updates, self.inserted + in_flight + steps) <=",
      "return -self._gap(self.updates, self.inserted + steps) <=",
      "samplers handed chunks without counting those in flight"),
    M("limiter-update-unchecked", LIMITER, "return self._gap(self.updates + k, self.inserted) <=",
      "return self._gap(self.updates, self.inserted) <=",
      "the learner's next updates not counted before it runs them"),
    M("limiter-units-swapped", LIMITER, "return self.s * updates - self.u * inserted",
      "return self.u * updates - self.s * inserted", "updates and env steps weighed the wrong way"),
    M("async-weights-every-chunk", RAY,
      "if self._weights is None or self._weights[0] < version:",
      "if True:", "the actor put in the object store for every chunk, not once per version"),
    M("async-lag-sign", RAY, "self._lags.append(version - used)",
      "self._lags.append(used - version)", "policy lag with its sign flipped"),
    M("async-env-steps-per-env", RAY, "            self.env_steps += self.chunk",
      "            self.env_steps += self.steps_per_env", "a chunk counted as one env's steps"),
    M("async-no-drain", RAY, "        while self._in_flight:\n            out += self._take(version, timeout=None)",
      "        while False:\n            out += self._take(version, timeout=None)",
      "a checkpoint taken with chunks still in flight"),
    # --- what a user sees of a run and a policy -------------------------------------------------------
    M("eval-same-start-states", EVAL, "seq = np.random.SeedSequence([self.seed, int(index)])",
      "seq = np.random.SeedSequence([self.seed, 0])", "every evaluation replays the same start states"),
    M("failed-start-kept", RUNFILES,
      "return (self._lock is not None and self._lock.fresh and not self.history",
      "return (False and self._lock.fresh and not self.history",
      "a run that failed in its warm-up leaves a half run behind"),
    M("wrappers-not-recorded", ENVS, "return tuple(w.name for w in env.spec.additional_wrappers)",
      "return ()", "a run on a wrapped env instance does not record its wrappers"),
    M("run-names-collide", RUNDIR, "if key not in _handed_out and not (Path(out) / name).exists():",
      "if True:", "two default run names are the same"),
    M("policy-nan-accepted", POLICY, "    check_finite(a)\n",
      "", "the JAX policy acts on NaN observations"),
    M("deploy-late-wakeup-uncounted", REALTIME,
      "missed = int(np.sum(np.diff(starts) * 1e3 > late_after)) + int(last_overran)",
      "missed = int(last_overran)", "a late wake-up is not a missed deadline"),
    M("deploy-hz-not-the-period", REALTIME, "env = MobileRobotEnv(path=path, params=replace(params, dt=1.0 / hz), **env_kwargs)",
      "env = MobileRobotEnv(path=path, params=params, **env_kwargs)", "the plant steps 20 ms whatever --hz says"),
    M("deploy-residual-without-base", REALTIME,
      "    controller = policy_controller(runtime, residual)\n    obs, _ = env.reset(seed=seed)",
      "    controller = policy_controller(runtime)\n    obs, _ = env.reset(seed=seed)",
      "the real-time drive of a residual policy leaves the classical controller out"),
    # --- the robot: reward and collision terms --------------------------------------------------------
    M("robot-speed-not-along", ROBOT, "v_along = self.state[3] * math.cos(head)  # speed along the path: circling is not progress",
      "v_along = self.state[3]", "the speed cost on |v|: circling counts as progress"),
    M("robot-collision-touch", ROBOT, "collided = gap < 0.0", "collided = gap < -0.05",
      "overlap of 5 cm is no collision"),
    M("robot-corridor-no-penalty", ROBOT, "            reward -= wts.corridor_penalty", "            pass",
      "leaving the corridor costs nothing"),
    M("robot-proximity-now", ROBOT, "ahead = self.predicted_gap(wts.horizon, closing_only", "ahead = self.predicted_gap(0.0, closing_only",
      "the proximity cost does not look ahead"),
    M("robot-receding-counts", ROBOT, "if closing_only and float(d0 @ dv) >= 0.0:", "if closing_only and float(d0 @ dv) >= 1e9:",
      "an obstacle moving away still charges proximity and excuses lateral error"),
    M("robot-success-after-collision", ROBOT, "success=done_path and not collided and not left)",
      "success=done_path)", "a drive that collided at the end counts as a success"),
    M("robot-clear-ignores-obstacles", ROBOT,
      "clear = min(1.0, max(0.0, ahead / wts.clear_gap))",
      "clear = 1.0", "the tracking cost charges detours around obstacles too"),
    M("robot-speed-never-excused", ROBOT, "speed = wts.speed * (clear if wts.speed_clear else 1.0)",
      "speed = wts.speed", "v8's speed term charges yielding to a closing obstacle"),
    M("robot-rate-l1-squared", ROBOT, "np.sum(np.sqrt(change**2 + wts.rate_width**2) - wts.rate_width))",
      "np.sum(change**2))", "v8's rate cost is the squared change, not the row's |change|"),
    M("robot-residual-unbounded", ROBOT,
      "            action = self._base_command + np.clip(action, -bound, bound)",
      "            action = self._base_command + action", "the residual's correction is not bounded"),
    M("robot-residual-stale-base", ROBOT,
      "        if self.residual:\n            self._base_command = self._classical_command()\n        return (self._noisy",
      "        return (self._noisy", "the residual env keeps the first base command: the classical controller stops"),
    M("robot-residual-base-unobserved", ROBOT,
      "            out += [self._base_command[0] / p.a_max, self._base_command[1] / p.alpha_max]",
      "            out += [0.0, 0.0]", "the observation hides the base command the action corrects"),
    M("residual-controller-unclipped", CLASSICAL,
      "        return np.clip(base + np.clip(correction, -self.bound, self.bound),",
      "        return np.clip(base + correction,", "the deployed residual correction is not bounded"),
    M("residual-controller-base-unobserved", CLASSICAL,
      "                               np.asarray(base / self.scale, np.float32)])",
      "                               np.zeros(2, np.float32)])", "the deployed policy does not see the base command"),
    M("discrete-zero-mean-accepted", RESOLVE,
      '    if getattr(algo, "actor_zero_mean", False):\n        raise ConfigError("actor_zero_mean',
      '    if False:\n        raise ConfigError("actor_zero_mean',
      "--actor-zero-mean accepted on a Discrete action space, where no mean head exists"),
    M("actor-zero-mean-ignored", BASE,
      "        return nets.zero_mean_head(actor, self.act_dim) if self.cfg.actor_zero_mean else actor",
      "        return actor", "actor_zero_mean: the untrained actor is no base controller"),
    M("zero-mean-head-bias-kept", NETS, '    last["b"] = last["b"].at[:n_mean].set(0.0)\n', "",
      "the mean head keeps its initial biases: the untrained policy is offset from the base"),
    M("robot-preview-world-frame", ROBOT, "out += [c * dx + sn * dy, -sn * dx + c * dy]",
      "out += [dx, dy]", "the path ahead in the world's frame, not the robot's"),
    # --- the run lifecycle and the config's checks that need the env ----------------------------------
    M("lifecycle-fork-fresh", LIFECYCLE,
      "            trainer.load_state_dict(origin.arrays, origin.meta, str(origin.source), fork=True)",
      "            pass", "a fork starts from fresh networks, not from its checkpoint"),
    M("lifecycle-model-counters-lost", LIFECYCLE,
      "trainer.adopt(origin.state, origin.iteration, origin.env_steps, origin.random_warmup)",
      "trainer.adopt(origin.state, 0, 0, origin.random_warmup)",
      "a run continued from a model restarts its counters"),
    M("hooks-user-dropped", BASETRAIN, "Checkpoints(self.signals), *hooks]", "Checkpoints(self.signals)]",
      "the user's hooks are never called"),
    M("presets-task-over-protocol", PRESETS,
      "                   if k not in PROTOCOL_OVER_TASK.get(protocol, ())}",
      "                   }", "fast takes the task table's gamma 0.999 on Hopper"),
    M("presets-algorithm-under-protocol", PRESETS,
      '    return [("protocol", {} if on_policy else dict(PROTOCOL_PRESETS[protocol])),\n'
      '            ("algorithm", dict(algo_preset)), ("task", task_values)]',
      '    return [("algorithm", dict(algo_preset)),\n'
      '            ("protocol", {} if on_policy else dict(PROTOCOL_PRESETS[protocol])),'
      ' ("task", task_values)]',
      "the protocol's preset wins over the algorithm's (TD3 takes fast's policy delay 3)"),
    M("nets-conv-ignores-strides", NETS, "    for layer, s in zip(layers, strides):\n        w = layer",
      "    for layer, s in zip(layers, [1] * len(layers)):\n        w = layer",
      "the conv encoder strides every layer by 1, whatever its settings say"),
    M("runtime-conv-ignores-strides", RUNTIME, "    for (w, b), s in zip(conv, strides):",
      "    for (w, b), s in zip(conv, [1] * len(conv)):",
      "the numpy encoder strides every layer by 1, whatever the file's header says"),
    M("config-image-obs-norm", RESOLVE, '    if getattr(algo, "obs_norm", False):\n',
      "    if False:\n", "obs_norm accepted on image observations"),
    M("runtime-forward-no-layer-norm", RUNTIME,
      '            h = layer_norm(h, layer["ln_scale"], layer["ln_bias"])', "            pass",
      "the numpy forward pass skips a hidden layer's LayerNorm"),
    # --- discrete actions ((D1)-(D5)) ---------------------------------------------------------
    M("discrete-target-max", DISCRETE,
      "    return jnp.sum(jnp.exp(next_logp) * (jnp.min(q_next, axis=0) - alpha * next_logp), axis=-1)",
      "    return jnp.sum(jnp.exp(next_logp) * (jnp.max(q_next, axis=0) - alpha * next_logp), axis=-1)",
      "(D1) takes the twins' maximum"),
    M("discrete-target-no-entropy", DISCRETE,
      "    return jnp.sum(jnp.exp(next_logp) * (jnp.min(q_next, axis=0) - alpha * next_logp), axis=-1)",
      "    return jnp.sum(jnp.exp(next_logp) * jnp.min(q_next, axis=0), axis=-1)",
      "(D1) drops the entropy term"),
    M("discrete-target-greedy", DISCRETE,
      "    return jnp.sum(jnp.exp(next_logp) * (jnp.min(q_next, axis=0) - alpha * next_logp), axis=-1)",
      "    return jnp.max(jnp.min(q_next, axis=0) - alpha * next_logp, axis=-1)",
      "(D1) a greedy max instead of the expectation under pi"),
    M("discrete-y-z-other-critic", DISCRETE,
      "        _, y_z = self.soft_targets(pick(q_next, index), pick(std_next, index), logp_a,",
      "        _, y_z = self.soft_targets(pick(q_next, index), pick(std_next[::-1], index), logp_a,",
      "(D2) sigma of the other critic than i_bar"),
    M("discrete-critic-wrong-action", DISCRETE,
      "        index = batch.action[:, 0].astype(jnp.int32)\n",
      "        index = (batch.action[:, 0].astype(jnp.int32) + 1) % self.n_actions\n",
      "the critic's loss reads another action's Q and sigma"),
    M("discrete-actor-no-probs", DISCRETE,
      "            return jnp.mean(jnp.sum(jnp.exp(logp) * (alpha * logp - q_min), axis=-1)), logp",
      "            return jnp.mean(jnp.sum(alpha * logp - q_min, axis=-1)), logp",
      "(D3) sums over actions without weighting by pi"),
    M("discrete-actor-ignores-risk", DISCRETE,
      "            q = q - self.cfg.risk_lambda * sigma", "            q = q",
      "(D3) risk_lambda does not reach the actor"),
    M("discrete-temperature-sign", DISCRETE,
      "        return entropy, entropy - self.target_entropy",
      "        return entropy, self.target_entropy - entropy",
      "(D4) alpha rises while the entropy is above its target"),
    M("discrete-host-draw-off-by-one", "policy/runtime.py",
      "    index = np.minimum((cdf < u).sum(axis=-1, keepdims=True), logits.shape[-1] - 1)",
      "    index = np.minimum((cdf <= u).sum(axis=-1, keepdims=True) + 1, logits.shape[-1] - 1)",
      "(D5) the host's draw is not pi"),
    M("discrete-crossq-wrong-half", DISCRETE,
      "                sg(q[:, n:]), sg(sigma[:, n:]), self.log_policy(state.actor, batch.next_obs),",
      "                sg(q[:, :n]), sg(sigma[:, :n]), self.log_policy(state.actor, batch.next_obs),",
      "CrossQ's form: the target reads the joint pass's first half (s), not s'"),
    M("discrete-target-online-critic", DISCRETE,
      "        (q_next, std_next), _ = self.tables(state.critic_target, batch.next_obs)",
      "        (q_next, std_next), _ = self.tables(state.critic, batch.next_obs)",
      "(D1)/(D2) read the online critics in place of the target critics"),
    M("discrete-target-online-actor", DISCRETE,
      "        next_logp = self.log_policy(state.actor_target, batch.next_obs)",
      "        next_logp = self.log_policy(state.actor, batch.next_obs)",
      "DSAC-T's target takes pi from the online actor, not the target actor"),
    M("discrete-sac-target-online-critic", DISCRETE,
      "        q_next = (self.action_values(state.critic_target, batch.next_obs)",
      "        q_next = (self.action_values(state.critic, batch.next_obs)",
      "discrete SAC's target reads the online critics"),
    M("discrete-sac-crossq-wrong-half", DISCRETE,
      "                  if self.target_networks else q[:, n:])",
      "                  if self.target_networks else q[:, :n])",
      "discrete SAC in CrossQ's form: the target reads the joint pass's first half"),
    # --- exact resume after a signal, sweeps, inputs, wrappers, robot paths, outputs ---------
    M("interrupt-checkpoint-restarts", HOOKS,
      "        path, size, secs = run.checkpoint(keep_episodes=not due)",
      "        path, size, secs = run.checkpoint()",
      "a signal's checkpoint restarts the episodes the straight run keeps"),
    M("replay-drops-the-return", SAMPLING,
      '        self._ep_return = np.array(meta["returns"], np.float64)',
      "        self._ep_return = np.zeros(self.num_envs)",
      "a replayed episode's return starts from zero"),
    M("replay-skips-the-check", SAMPLING,
      '            if not same or total != meta["returns"][i]:',
      "            if False:",
      "an env that replays to another state is taken as continued"),
    M("resume-no-fallback", CKPT,
      "            damaged.append((path, str(exc)))\n            continue",
      "            damaged.append((path, str(exc)))\n            raise",
      "a truncated newest checkpoint stops the resume instead of the one before"),
    M("plan-task-major", SUITE,
      "    return sorted(runs, key=lambda r: seeds.index(r.seed))", "    return runs",
      "a sweep cut short has all seeds of a few tasks"),
    M("sweep-restarts-a-finished-run", SUITE,
      '    if foreign or (kept and not overwrite):', '    if foreign:',
      "a finished run without checkpoints is started again without --overwrite"),
    M("train-args-experiment-flags-pass", CLI_SUITE,
      "    for r in runs[:1]:  # every run of a sweep carries the same flags",
      "    for r in runs[:0]:  # every run of a sweep carries the same flags",
      "--train-args overrides the experiment's own --protocol"),
    M("report-says-nothing-of-missing-runs", REPORT,
      "            if notes and (task, a) in notes:", "            if False:",
      "a half-finished sweep's cells do not say which runs are missing"),
    M("input-link-not-resolved", RUNDIR,
      "        return path.resolve().is_relative_to(folder.resolve())",
      "        return path.absolute().is_relative_to(folder.absolute())",
      "an input reached through a link into the run directory is not seen as inside it"),
    M("reward-statistics-not-frozen", ENVS,
      "    wrappers = [] if env is None else (_chain(env, NormalizeObservation)\n"
      "                                       + _chain(env, NormalizeReward))",
      "    wrappers = [] if env is None else _chain(env, NormalizeObservation)",
      "evaluating moves NormalizeReward's statistics"),
    M("robot-arcs-one-way", ROBOT,
      "        k = float(rng.uniform(0.1, 0.4)) * float(rng.choice([-1.0, 1.0]))",
      "        k = float(rng.uniform(0.1, 0.4))", "the training family's arcs all turn left"),
    M("robot-path-unbounded", ROBOT,
      "        if self.length > MAX_PATH_LENGTH:", "        if False:",
      "a path of kilometres is taken"),
    M("output-written-in-place", OUTPUTS,
      "        with serialization.atomic_file(path) as f:\n            yield f",
      '        with open(path, "wb") as f:\n            yield f',
      "an output is written in place: a full disk leaves a truncated file"),
    M("resumed-warmup-drops-returns", OFFPOLICY,
      "        if steps == 0:  # done (a resumed run): the returns since are the training's to log\n"
      "            return\n", "",
      "a resumed run drops the training returns finished before its checkpoint"),
    M("autoreset-not-recorded", SAMPLING,
      "            self.records = [_reset_record(self.env, None)]\n", "",
      "an episode begun by an autoreset is replayed from the first episode's seed"),
    M("onnx-nan-passes", EXPORT,
      '    x = g.node("Reshape", ["obs", shape], "observation_has_nan_refused")',
      '    x = "obs"', "the ONNX export returns NaN actions for a NaN observation"),
    M("run-name-unchecked", RESOLVE, "    check_run_name(run.run_name)\n", "",
      "--run-name ../x writes outside --out"),
    M("discrete-log-std-accepted", RESOLVE,
      "    if moved:\n        raise ConfigError(f\"{' / '.join(moved)} clamp",
      "    if False:\n        raise ConfigError(f\"{' / '.join(moved)} clamp",
      "--log-std-min/max accepted on a Discrete action space, where nothing reads them"),
    M("algorithm-built-unchecked", REGISTRY, "    _load(OBSERVATION_CHECK)(name, cfg, obs_dim)",
      "    pass", "an algorithm built directly skips the observation checks"),
    M("discrete-actor-target-critic", DISCRETE,
      "        (q, sigma), _ = self.tables(critic, obs)\n        if self.cfg.risk_lambda:",
      "        (q, sigma), _ = self.tables(state.critic_target, obs)\n        if self.cfg.risk_lambda:",
      "(D3) DSAC-T's actor against the target critics"),
    M("discrete-sac-actor-target-critic", DISCRETE,
      "        q_min = jax.lax.stop_gradient(jnp.min(self.action_values(state.critic, obs), axis=0))",
      "        q_min = jax.lax.stop_gradient(jnp.min(self.action_values(state.critic_target, obs), axis=0))",
      "(D3) discrete SAC's actor against the target critics"),
    M("shared-encoder-stale-without-targets", DSAC,
      "        return self.share_encoder(state._replace(step=state.step + 1)), metrics",
      "        return state._replace(step=state.step + 1), metrics",
      "after an update the actor keeps its old copy of critic 1's encoder"),
    M("discrete-sac-target-policy", DISCRETE,
      "        next_logp = self.log_policy(state.actor, batch.next_obs)\n        soft = soft_value(",
      "        next_logp = self.log_policy(state.actor, batch.obs)\n        soft = soft_value(",
      "discrete SAC's target reads pi at s, not at s'"),
]

#: Survivors that cannot change behaviour, with the reason. Left out of the catalogue as
#: equivalent: dropping the stop_gradient on sigma before the moving averages (the surrogate
#: stops the gradient through b and omega itself).
EXPLAINED: dict[str, str] = {}

# Which tests run for which module: the fast maths tests, each able to catch that module's
# mistakes (a mutant outside the DSAC update may need the trainer tests as well).
_ALGO_UNIT = ["tests/test_critic_gradient.py", "tests/test_algorithm.py", "tests/test_dsac_maths.py"]
_BASELINE_UNIT = ["tests/test_baselines.py", "-k", "not trains_through and not resume"]
_BASE_UNIT = _ALGO_UNIT + ["tests/test_baselines.py", "-k", "host_acting or not trains_through"
                          " and not resume and not gae and not ppo and not trpo and not conjugate"
                          " and not line_search and not kl"]
TESTS = {
    DSAC: _ALGO_UNIT + ["tests/test_images.py::"
                        "test_fast_on_images_renormalises_the_conv_features_of_both_halves_and_shares_the_encoder"],
    BASE: _BASE_UNIT + ["tests/test_robot.py::test_a_freshly_initialised_residual_policy_is_the_classical_controller"],
    ADDONS: _BASE_UNIT,
    PROGRAM: _BASE_UNIT,
    SAC: _BASELINE_UNIT,
    TD3: _BASELINE_UNIT,
    ONP: _BASELINE_UNIT,
    NETS: ["tests/test_networks.py", "tests/test_critic_gradient.py", "tests/test_algorithm.py",
           "tests/test_images.py::test_the_encoder_takes_its_kernels_and_strides_from_the_settings",
           "tests/test_baselines.py::test_host_acting_is_the_same_policy_as_the_jitted_one",
           "tests/test_robot.py::test_a_freshly_initialised_residual_policy_is_the_classical_controller"],
    REPLAY: ["tests/test_replay.py", "tests/test_images.py", "tests/test_plumbing.py", "-k",
             "replay or frame or buffer"],
    METRICS: ["tests/test_metrics.py", "tests/test_suite.py", "-k",
              "final or bias or confidence or soft or metric or iqm or bootstrap or cost or aligned"],
    EVAL: ["tests/test_metrics.py", "tests/test_suite.py", "tests/test_training.py", "-k",
           "bias or soft or start_states"],
    # the plumbing: the behaviour tests of each part (pytest -k matches file names too)
    SAMPLING: ["tests/test_training.py", "tests/test_checkpoint.py", "tests/test_plumbing.py",
               "-k", "not kill and not pickle"],
    ENVS: ["tests/test_images.py", "tests/test_runs.py", "tests/test_user_files.py",
           "tests/test_plumbing.py", "tests/test_faults.py", "-k", "repeat or without_a_positive"
           " or stack or gray or unbounded or bounds or normalize or wrapper or plumbing or"
           " frozen_while"],
    SERIAL: ["tests/test_checkpoint.py", "tests/test_plumbing.py", "-k", "not kill"],
    MIGRATE: ["tests/test_checkpoint.py", "tests/test_plumbing.py", "-k", "not kill"],
    CKPT: ["tests/test_checkpoint.py", "tests/test_plumbing.py", "-k", "not kill"],
    EVALLOG: ["tests/test_training.py", "tests/test_checkpoint.py", "tests/test_plumbing.py",
              "-k", "not kill and not pickle"],
    BASETRAIN: ["tests/test_training.py", "tests/test_plumbing.py", "tests/test_lifecycle.py",
                "tests/test_user_files.py::test_a_nan_env_leaves_no_half_run_behind"],
    RUNFILES: ["tests/test_training.py", "tests/test_plumbing.py",
                "tests/test_user_files.py::test_a_nan_env_leaves_no_half_run_behind"],
    HOOKS: ["tests/test_training.py", "tests/test_plumbing.py",
            "tests/test_checkpoint.py::test_ctrl_c_then_resume_equals_straight_through"],
    SUITE: ["tests/test_suite.py", "tests/test_faults.py", "-k",
            "seed_major or sweep_owns or restart or curve"],
    CLI_SUITE: ["tests/test_faults.py", "tests/test_newer_surfaces.py", "-k", "train_args"],
    REPORT: ["tests/test_metrics.py", "-k", "report"],
    COMPONENTS: ["tests/test_user_files.py", "tests/test_plumbing.py", "-k",
                 "warm or budget or banner or plumbing"],
    RUNDIR: ["tests/test_runs.py", "tests/test_user_files.py", "tests/test_faults.py", "-k",
             "overwrite or refused or lock or folder or locked or user_files or unique"
             " or link_or or read_only"],
    OUTPUTS: ["tests/test_user_files.py", "tests/test_faults.py", "-k",
              "export or output or video or unwritable or full_disk"],
    RUNTIME: ["tests/test_export.py", "tests/test_user_files.py", "tests/test_networks.py",
              "tests/test_discrete.py", "-k", "export or nan or numpy or cdf"],
    EXPORT: ["tests/test_export.py",
             "tests/test_faults.py::test_the_onnx_export_fails_on_a_nan_observation_instead_of_acting"],
    OFFPOLICY: ["tests/test_checkpoint.py", "-k", "ctrl_c"],
    REGISTRY: ["tests/test_faults.py::test_an_algorithm_built_directly_gets_the_observation_checks",
               "tests/test_registry.py"],
    DISCRETE: ["tests/test_discrete.py", "-k", "not resumes and not instance"],
    ROBOT: ["tests/test_robot.py", "tests/test_plumbing.py",
            "tests/test_faults.py::test_a_robot_path_of_kilometres_is_refused_at_once", "-k",
            "not shipped"],
    RAY: ["tests/test_ray.py", "-k", "store_what or reproduces or async"],
    LIMITER: ["tests/test_rate_limiter.py"],
    POLICY: ["tests/test_user_files.py", "tests/test_api.py", "-k", "nan or predict"],
    REALTIME: ["tests/test_user_files.py", "tests/test_robot.py", "-k",
               "late_wake or hz_sets or deployed_residual"],
    CLASSICAL: ["tests/test_robot.py", "-k", "residual or zero_correction or classical"],
    LIFECYCLE: ["tests/test_lifecycle.py"],
    PRESETS: ["tests/test_config.py"],
    GUARD: ["tests/test_runs.py", "-k", "guard"],
    RESOLVE: ["tests/test_obs_norm.py", "tests/test_images.py", "tests/test_faults.py", "-k",
              "refuse or checks_the_config or run_name or discrete_settings"],
}


def run_tests(pythonpath: Path, tests: list[str], timeout: float) -> tuple[str, float]:
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "JAX_PLATFORMS": "cpu",
           "MPLBACKEND": "Agg", "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false",
           # programs a mutant does not change compile once for the whole run
           "JAX_COMPILATION_CACHE_DIR": str(CACHE), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5"}
    # test files not written yet are left out (to measure a catalogue against older tests)
    tests = [t for t in tests if not t.startswith("tests/") or (ROOT / t.split("::")[0]).exists()]
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t
    dt = time.perf_counter() - t
    if p.returncode == 0:
        return "passed", dt
    if p.returncode == 1:
        return "failed", dt
    raise RuntimeError(f"pytest could not run {tests} (exit {p.returncode}):\n{p.stdout[-2000:]}"
                       f"\n{p.stderr[-2000:]}")


def scratch_copy(into: Path) -> Path:
    dst = into / "src" / "dsact"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(SRC, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return into / "src"


def unguarded(rev: str) -> list[str]:
    """The functions of ``src/dsact`` that ``git diff REV`` changes and that no mutant of the
    catalogue touches (no mutant's source text lies inside them): what a change's tests are
    not shown to guard. One ``module: function (lines)`` per entry."""
    import ast
    import re

    diff = subprocess.run(["git", "diff", "-U0", rev, "--", "src/dsact"], cwd=ROOT,
                          capture_output=True, text=True, check=True).stdout
    changed: dict[str, set[int]] = {}
    module = None
    for line in diff.splitlines():
        if line.startswith("+++ "):
            name = line[4:].removeprefix("b/")
            module = name.removeprefix("src/dsact/") if name.endswith(".py") else None
        elif line.startswith("@@") and module:
            m = re.match(r"@@ -\S+ \+(\d+)(?:,(\d+))? @@", line)
            start, count = int(m.group(1)), int(m.group(2) or 1)
            changed.setdefault(module, set()).update(range(start, start + max(count, 1)))
    out = []
    for module, lines in sorted(changed.items()):
        path = SRC / module
        if not path.is_file():
            continue
        text = path.read_text()
        covered = []
        for m in MUTANTS:
            if m.module == module and m.old in text:
                first = text[:text.index(m.old)].count("\n") + 1
                covered.append(range(first, first + m.old.count("\n") + 1))
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            span = range(node.lineno, node.end_lineno + 1)
            inner = [n for n in ast.walk(node) if n is not node
                     and isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
            own = set(span) - {i for n in inner for i in range(n.lineno, n.end_lineno + 1)}
            if own & lines and not any(set(r) & set(span) for r in covered):
                out.append(f"{module}: {node.name} (lines {node.lineno}-{node.end_lineno})")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--unguarded", metavar="REV", default=None,
                    help="list the functions `git diff REV` changes that no mutant touches,"
                         " and exit")
    ap.add_argument("--module", nargs="+", default=None, help="e.g. algos/dsac.py networks.py")
    ap.add_argument("--only", nargs="+", default=None, help="mutant ids")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant's tests")
    ap.add_argument("--jobs", type=int, default=2, help="mutants tested at a time")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    if args.unguarded is not None:
        found = unguarded(args.unguarded)
        print("\n".join(found) if found else "every changed function has a mutant")
        return 0
    chosen = [m for m in MUTANTS if (args.module is None or m.module in args.module)
              and (args.only is None or m.id in args.only)]
    ids = [m.id for m in MUTANTS]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise SystemExit(f"duplicate mutant ids: {sorted(dup)}")
    for m in MUTANTS:  # every mutant must apply to today's source
        n = (SRC / m.module).read_text().count(m.old)
        if n != 1:
            raise SystemExit(f"mutant {m.id}: its source text occurs {n} times in {m.module}"
                             " (must be once); update the catalogue")
    if args.list:
        for m in chosen:
            print(f"{m.id:32s} {m.module:24s} {m.what}")
        return 0
    t_start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="dsact-mutants-") as tmp:
        tmp = Path(tmp)
        path = scratch_copy(tmp)
        probe = subprocess.run([sys.executable, "-c", "import dsact; print(dsact.__file__)"],
                               env={**os.environ, "PYTHONPATH": str(path)}, capture_output=True,
                               text=True, cwd=ROOT)
        if not probe.stdout.strip().startswith(str(path)):
            raise SystemExit(f"the scratch copy is not what Python imports ({probe.stdout.strip()}"
                             f" {probe.stderr.strip()[-300:]})")
        modules = sorted({m.module for m in chosen})
        for mod in modules:  # the unmutated tree must pass each module's tests
            outcome, dt = run_tests(path, TESTS[mod], args.timeout)
            if outcome != "passed":
                raise SystemExit(f"the tests for {mod} do not pass on the unmutated tree ({outcome})")
            print(f"baseline {mod}: passed in {dt:.0f} s", flush=True)
        def one(job):
            k, m = job
            path = scratch_copy(tmp / f"w{k % args.jobs}")
            target = path / "dsact" / m.module
            target.write_text(target.read_text().replace(m.old, m.new))
            outcome, dt = run_tests(path, TESTS[m.module], args.timeout)
            status = "survived" if outcome == "passed" else "killed"
            print(f"{status:8s} {m.id:32s} {m.module:24s} {dt:5.0f} s  {m.what}", flush=True)
            return {"id": m.id, "module": m.module, "what": m.what, "status": status,
                    "outcome": outcome, "seconds": round(dt, 1)}

        # worker k % jobs owns scratch directory w<k % jobs>: jobs run in lock step batches
        from concurrent.futures import ThreadPoolExecutor
        jobs = list(enumerate(chosen))
        with ThreadPoolExecutor(args.jobs) as pool:
            for start in range(0, len(jobs), args.jobs):
                results += list(pool.map(one, jobs[start:start + args.jobs]))
    print()
    print(f"{'module':24s} {'generated':>9s} {'killed':>7s} {'survived':>8s}")
    for mod in sorted({r["module"] for r in results}):
        rs = [r for r in results if r["module"] == mod]
        k = sum(r["status"] == "killed" for r in rs)
        print(f"{mod:24s} {len(rs):9d} {k:7d} {len(rs) - k:8d}")
    killed = sum(r["status"] == "killed" for r in results)
    print(f"{'all':24s} {len(results):9d} {killed:7d} {len(results) - killed:8d}"
          f"   ({100 * killed / max(1, len(results)):.1f}% killed, {time.perf_counter() - t_start:.0f} s)")
    survivors = [r for r in results if r["status"] == "survived"]
    for r in survivors:
        print(f"survivor: {r['id']} ({r['module']}): {r['what']}"
              + (f" -- equivalent: {EXPLAINED[r['id']]}" if r["id"] in EXPLAINED else ""))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    bad = [r for r in survivors if r["id"] not in EXPLAINED]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
