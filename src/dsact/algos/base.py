"""What every off-policy algorithm shares: networks on flat or image observations, acting,
Polyak averaging; the compiled update loop (:mod:`dsact.algos.program`) and the optional
features (:mod:`dsact.algos.addons`) are composed in.

An algorithm subclasses :class:`OffPolicyAlgorithm` and writes three things: ``init(key)``
(its state pytree, with the policy parameters under ``.actor``), ``_step(state, batch,
phase=None)`` (one pure update returning ``(state, metrics)``; it asks :meth:`actor_due`
whether the delayed actor step is due and branches with :meth:`branch`) and
``act(params, obs, key, deterministic)``.
With ``obs_norm`` the state also holds :class:`ObsStats`; the update normalises its batch
with them before ``_step`` sees it, and :meth:`OffPolicyAlgorithm.policy_actor` folds them
into the actor's first layer, so whatever acts, saves or exports a policy reads raw
observations and needs no statistics of its own.
Metrics that are only computed on some iterations (the delayed actor update) are NaN on the
others; the loop and the trainer average them over the iterations that computed them.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import networks as nets
from ..config import AlgoConfig
from ..config.resolve import observation_shape
from .addons import Caps, CrossQ, ObsNorm, SharedEncoder, fold_obs_stats, normalize_obs
from .batch import Batch
from .program import UpdateProgram


def polyak(tau: float, target: Any, online: Any) -> Any:
    """target <- (1 - tau) target + tau online, leaf by leaf."""
    return jax.tree_util.tree_map(lambda t, p: (1.0 - tau) * t + tau * p, target, online)


def adam(lr: float, b1: float = 0.9) -> optax.GradientTransformation:
    """The paper's Adam (0.9, 0.999) everywhere (eq. (13)); ``b1``: adam_beta1 (CrossQ: 0.5)."""
    return optax.adam(lr, b1=b1, b2=0.999)


def action_bounds(act_low, act_high):
    """(act_dim, (center, half_range)) of a finite action box."""
    low = np.asarray(act_low, np.float32).reshape(-1)
    high = np.asarray(act_high, np.float32).reshape(-1)
    return low.shape[0], ((high + low) / 2.0, (high - low) / 2.0)


def init_critics(key, make, n: int) -> Any:
    """``n`` networks ``make(key)``: a tuple of separate parameter trees for twin (or single)
    critics, whose matmuls XLA's CPU backend runs fastest one by one, and whose gradients then
    need no slicing of a stacked array (measured 8% on the DSAC-T update at the Humanoid
    shape); one tree stacked on a leading axis for larger ensembles (RAC-SAC), run as vmap."""
    trees = [make(k) for k in jax.random.split(key, n)]
    if n <= 2:
        return tuple(trees)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


class OffPolicyAlgorithm(UpdateProgram, SharedEncoder, Caps, ObsNorm, CrossQ):
    """Base of DSAC, SAC, TD3/DDPG and RAC-SAC (see the module docstring): the networks,
    acting and the policy's parameters here; the compiled update in
    :class:`~dsact.algos.program.UpdateProgram`; the optional features as the add-ons of
    :mod:`dsact.algos.addons`."""

    name = "off-policy"
    #: Metrics that describe the update but that it does not use; the trainer's divergence
    #: guard skips them (it judges the state and the quantities the update uses).
    diagnostic_metrics: tuple[str, ...] = ()

    def __init__(self, cfg: AlgoConfig, obs_dim: int | tuple[int, ...], act_low, act_high):
        self.cfg = cfg
        self.obs_shape = observation_shape(obs_dim)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.image = len(self.obs_shape) == 3
        self.conv_strides = tuple(cfg.conv_strides)  # static: the encoder's, read by every pass
        self.act_dim, self.bounds = action_bounds(act_low, act_high)  # (center, half_range)
        self.shared_encoder = self._encoder_setting()
        # CrossQ's pieces (read in this order, so a simba network never reads its *_norm)
        self.batch_renorm = cfg.critic_network == "mlp" and cfg.critic_norm == "batchrenorm"
        self.actor_batch_renorm = cfg.actor_network == "mlp" and cfg.actor_norm == "batchrenorm"
        self.target_networks = bool(cfg.target_networks)
        self._fold = jax.jit(self._plain_actor)
        self.compile_programs()

    def init_net(self, key, out_size: int, extra_inputs: int = 0, critic: bool = False):
        """A network from the observation (plus ``extra_inputs`` more features, e.g. the
        action) to ``out_size`` outputs: the MLP of ``hidden_sizes``, after the conv encoder
        on image observations (then ``{"conv", "mlp"}``, see :func:`networks.embed`).
        ``critic``: a critic's network: ``critic_network`` (the MLP, with the hidden-layer
        normalisation of ``critic_norm``, or SimBa's residual network); else the actor's,
        ``actor_network``."""
        cfg = self.cfg

        def head(k, n_in):
            if critic and cfg.critic_network == "simba":
                return nets.init_residual(k, n_in, cfg.critic_width, cfg.critic_blocks, out_size)
            if not critic and cfg.actor_network == "simba":
                return nets.init_residual(k, n_in, cfg.actor_width, cfg.actor_blocks, out_size)
            norm = critic and cfg.critic_norm == "layernorm"
            renorm = self.batch_renorm if critic else self.actor_batch_renorm
            hidden = (critic and cfg.critic_hidden_sizes) or cfg.hidden_sizes
            return nets.init_mlp(k, [n_in, *hidden, out_size], norm, renorm)

        if not self.image:
            return head(key, self.obs_dim + extra_inputs)
        k_conv, k_mlp = jax.random.split(key)
        channels, kernels = tuple(cfg.conv_channels), tuple(cfg.conv_kernels)
        feats = nets.embedding_size(self.obs_shape, channels, kernels, self.conv_strides)
        return {"conv": nets.init_conv(k_conv, self.obs_shape[-1], channels, kernels),
                "mlp": head(k_mlp, feats + extra_inputs)}

    def init_actor(self, key):
        """The tanh-Gaussian actor's network (``actor_io``), its mean head zeroed with
        ``actor_zero_mean`` (:func:`networks.zero_mean_head`)."""
        actor = self.init_net(key, *self.actor_io)
        return nets.zero_mean_head(actor, self.act_dim) if self.cfg.actor_zero_mean else actor

    def actor_sample(self, state, actor, obs, key):
        """``(action, log_prob, running)`` for the actor's loss: the reparameterised sample of
        ``actor`` (as :meth:`actor_in_loss` sees it), with ``actor_norm batchrenorm`` in batch
        renormalisation's train mode (``running``: the new statistics; None without it)."""
        renorm = self.renorm_mode(state, actor=True)
        out = nets.sample_action(self.actor_in_loss(actor), obs, key, **self._policy_kw(),
                                 train_encoder=not self.shared_encoder, renorm=renorm)
        return out if renorm is not None else (*out, None)

    def _train_step(self, state, batch: Batch, phase: int | None = None):
        """``_step`` on the batch as the networks read it: with ``obs_norm``, the statistics
        first take in this batch's observations, then obs and next_obs are normalised."""
        state, batch = self.normalised_batch(state, batch)
        return self._step(state, batch, phase=phase)

    def policy_actor(self, state):
        """The actor's parameters as a plain policy that reads raw observations:
        ``state.actor``, or with ``actor_norm batchrenorm`` and ``obs_norm`` the actor with its
        running statistics folded into its layers (:func:`networks.fold_batch_renorm`) and the
        observation statistics into its first layer (:func:`fold_obs_stats`). Everything that
        acts, evaluates, saves or exports a policy takes its parameters from here."""
        if not (self.cfg.obs_norm or self.actor_batch_renorm):
            return state.actor
        return self._fold(state)

    def _plain_actor(self, state):
        actor = nets.fold_batch_renorm(state.actor) if self.actor_batch_renorm else state.actor
        return fold_obs_stats(actor, state.obs_stats) if self.cfg.obs_norm else actor

    # --- to be written by each algorithm ----------------------------------------------------
    def init(self, key: jax.Array):
        raise NotImplementedError

    def _step(self, state, batch: Batch, phase: int | None = None):
        raise NotImplementedError

    def act(self, actor_params, obs, key, deterministic: bool):
        raise NotImplementedError

    # --- shared -----------------------------------------------------------------------------

    def host_act(self, actor_params, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exploration actions computed in numpy on the host (``actor_params``: numpy arrays).
        The trainer acts this way so that env stepping runs while the device computes the
        update: on XLA's CPU backend a jitted act call would queue behind the in-flight update.
        Default: the tanh-Gaussian policy of DSAC and SAC."""
        c = self.cfg
        out = nets.mlp_numpy(actor_params, obs, c.activation, self.conv_strides)
        # slices, not np.split: 1.12-1.15x the host actions/s at HalfCheetah's shape
        # (`dsact bench actor --obs-dim 17 --act-dim 6`)
        mean, log_std = out[..., :self.act_dim], out[..., self.act_dim:]
        log_std = np.clip(log_std, c.log_std_min, c.log_std_max)
        u = mean + np.exp(log_std) * rng.standard_normal(mean.shape, np.float32)
        center, half = self.bounds
        return (center + half * np.tanh(u)).astype(np.float32)

    def extra_policy_inputs(self) -> tuple[float, ...]:
        """Fixed values the policy's input has after the observation when acting (none here;
        RAC-SAC's beta); export folds them into the first layer."""
        return ()

    def make_act_fn(self, deterministic: bool):
        """A jitted ``act(actor_params, obs, key, counter) -> action``; the key is folded with
        the counter on the device, so the host never splits keys (one round trip per step)."""
        def act(params, obs, key, counter):
            key = jax.random.fold_in(key, counter)
            return self.act(params, jnp.asarray(obs, jnp.float32), key, deterministic)
        return jax.jit(act)

    def bias_probe(self, state, obs, key):
        """``(action, log_prob, q_estimate, alpha)`` for the value-bias estimator: a sample of
        the behaviour policy, its log-density (0 for deterministic policies), the value the
        algorithm believes (twin minimum where there are twins) and the entropy weight."""
        raise NotImplementedError

    def make_bias_probe(self):
        def probe(state, obs, key, counter):
            obs = jnp.asarray(obs, jnp.float32)
            if self.cfg.obs_norm:
                obs = normalize_obs(state.obs_stats, obs)
            return self.bias_probe(state, obs, jax.random.fold_in(key, counter))
        return jax.jit(probe)

    def _policy_kw(self):
        c = self.cfg
        return dict(bounds=self.bounds, activation=c.activation,
                    log_std_min=c.log_std_min, log_std_max=c.log_std_max,
                    strides=self.conv_strides)

