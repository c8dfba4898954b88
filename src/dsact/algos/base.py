"""What every off-policy algorithm shares: the jitted update loop, acting, Polyak averaging.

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

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import networks as nets
from ..config import CONV_CHANNELS, AlgoConfig, ConfigError


def observation_shape(obs_dim) -> tuple[int, ...]:
    """A flat size (int) or an image shape (H, W, C) as a shape tuple."""
    shape = (int(obs_dim),) if np.ndim(obs_dim) == 0 else tuple(int(x) for x in obs_dim)
    if len(shape) not in (1, 3) or min(shape) < 1:
        raise ConfigError(f"observations must be flat vectors or (height, width, channels)"
                          f" images; got shape {shape}")
    return shape


class Batch(NamedTuple):
    """A minibatch of transitions; ``terminated`` is 1.0 only for true terminal states."""
    obs: jax.Array          # (B, obs_dim)
    action: jax.Array       # (B, act_dim), in the env's action units
    reward: jax.Array       # (B,), already multiplied by the reward scale
    next_obs: jax.Array     # (B, obs_dim)
    terminated: jax.Array   # (B,)


#: Folded into the actor step's key for the CAPS spatial noise, so that the switch leaves the
#: other random draws as they were.
CAPS_STREAM = 0x0CA95
#: Inside the square root of the CAPS distances: a finite gradient where two actions are equal.
CAPS_EPS = 1e-8


class ObsStats(NamedTuple):
    """Running mean and (population) variance of the observations in the update's batches,
    over every batch so far (``obs_norm``); count 0 (mean 0, variance 1) before the first."""
    count: jax.Array  # () float32
    mean: jax.Array   # (obs_dim,)
    var: jax.Array    # (obs_dim,)


#: Inside the square root of the observation normaliser's variance (SimBa's RSNorm: 1e-8).
OBS_NORM_EPS = 1e-8


def merge_obs_stats(stats: ObsStats, obs: jax.Array) -> ObsStats:
    """``stats`` updated with a batch ``obs`` (B, obs_dim) by the pairwise formulas (Chan,
    Golub and LeVeque 1979): exact for any split into batches, no sum of squares to lose."""
    n_b = jnp.asarray(obs.shape[0], jnp.float32)
    mean_b, var_b = jnp.mean(obs, axis=0), jnp.var(obs, axis=0)
    n = stats.count + n_b
    delta = mean_b - stats.mean
    mean = stats.mean + delta * (n_b / n)
    m2 = stats.var * stats.count + var_b * n_b + jnp.square(delta) * (stats.count * n_b / n)
    return ObsStats(n, mean, m2 / n)


def normalize_obs(stats: ObsStats, obs: jax.Array) -> jax.Array:
    """(obs - mean) / sqrt(var + OBS_NORM_EPS) on the observation's entries; not clipped, so
    that :func:`fold_obs_stats` is exact."""
    return (obs - stats.mean) / jnp.sqrt(stats.var + OBS_NORM_EPS)


def fold_obs_stats(net, stats: ObsStats):
    """The network whose first layer reads raw observations as ``net`` reads normalised
    ones: x W + b with x = (o - m) / s is o (W / s) + (b - (m / s) W), on the first
    ``obs_dim`` input rows (inputs after them, e.g. RAC-SAC's beta, are not normalised)."""
    scale = 1.0 / jnp.sqrt(stats.var + OBS_NORM_EPS)
    first = net[0]
    d = stats.mean.shape[0]
    w_obs = first["w"][:d] * scale[:, None]
    b = first["b"] - (stats.mean * scale) @ first["w"][:d]
    return [{**first, "w": jnp.concatenate([w_obs, first["w"][d:]], axis=0), "b": b},
            *net[1:]]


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


class OffPolicyAlgorithm:
    """Base of DSAC, SAC, TD3/DDPG and RAC-SAC (see the module docstring)."""

    name = "off-policy"
    #: Metrics that describe the update but that it does not use; the trainer's divergence
    #: guard skips them (it judges the state and the quantities the update uses).
    diagnostic_metrics: tuple[str, ...] = ()

    def __init__(self, cfg: AlgoConfig, obs_dim: int | tuple[int, ...], act_low, act_high):
        self.cfg = cfg
        self.obs_shape = observation_shape(obs_dim)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.image = len(self.obs_shape) == 3
        self.act_dim, self.bounds = action_bounds(act_low, act_high)  # (center, half_range)
        self.shared_encoder = self._encoder_setting()
        if self.image and getattr(cfg, "caps_spatial", 0.0):
            raise ConfigError("caps_spatial perturbs flat observations; on images use"
                              " caps_temporal only")
        if self.image and cfg.actor_network != "mlp":
            raise ConfigError("actor_network simba takes flat observations; on images the actor"
                              " is the conv encoder and an MLP (leave actor_network mlp)")
        if self.image and cfg.obs_norm:
            raise ConfigError("obs_norm normalises flat observations; image pixels are"
                              " scaled to [0, 1] by the encoder (leave obs_norm off)")
        # CrossQ's pieces (read in this order, so a simba network never reads its *_norm)
        self.batch_renorm = cfg.critic_network == "mlp" and cfg.critic_norm == "batchrenorm"
        self.actor_batch_renorm = cfg.actor_network == "mlp" and cfg.actor_norm == "batchrenorm"
        self.target_networks = bool(cfg.target_networks)
        if self.image and (self.batch_renorm or self.actor_batch_renorm
                           or not self.target_networks):
            raise ConfigError("critic_norm / actor_norm batchrenorm and target_networks off take"
                              " flat observations only")
        self._fold = jax.jit(self._plain_actor)
        single = lambda state, batch, n: self._update_loop(  # noqa: E731
            state, jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], batch), n)
        # (plain, donating) pairs: a donating call may write the new state into the old
        # state's buffers, which saves XLA copying every leaf into the loop (1.07x at the
        # Humanoid shape, benchmarks/learner_ab.py), but the state passed in is deleted.
        self._loop = (jax.jit(self._update_loop), jax.jit(self._update_loop, donate_argnums=0))
        self._single = (jax.jit(single), jax.jit(single, donate_argnums=0))
        self._one = np.int32(1)
        self._phased: dict[tuple[bool, int], Any] = {}

    # --- networks on flat or image observations -------------------------------------------
    def _encoder_setting(self) -> bool:
        """Whether the actor shares critic 1's encoder; refuses encoder settings on flat
        observations, where there is no encoder to set."""
        cfg = self.cfg
        if not self.image:
            if cfg.encoder != "separate" or tuple(cfg.conv_channels) != CONV_CHANNELS:
                raise ConfigError(
                    f"encoder / conv_channels apply to image observations; this env's"
                    f" observations are flat ({self.obs_dim} values): leave them at their defaults")
            return False
        try:
            nets.conv_output_shape(self.obs_shape, cfg.conv_channels)
        except ValueError as exc:  # an image smaller than the encoder's 96-pixel field
            raise ConfigError(f"{exc}; the paper's encoder takes images of at least 96x96")
        return cfg.encoder == "shared"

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
        channels = tuple(cfg.conv_channels)
        feats = nets.embedding_size(self.obs_shape, channels)
        return {"conv": nets.init_conv(k_conv, self.obs_shape[-1], channels),
                "mlp": head(k_mlp, feats + extra_inputs)}

    def actor_in_loss(self, actor):
        """The actor as its loss sees it: with a shared encoder, the encoder is critic 1's
        and the actor's gradient does not train it (stop-gradient), as in pixel SAC."""
        if not self.shared_encoder:
            return actor
        return {"conv": jax.lax.stop_gradient(actor["conv"]), "mlp": actor["mlp"]}

    def share_encoder(self, state):
        """With a shared encoder: the actor (and its target) take critic 1's encoder, so the
        policy acts with the features the critic's gradient trained. No-op otherwise."""
        if not self.shared_encoder:
            return state
        # critics on images are a tuple (ensembles, stacked, are RAC-SAC's, which refuses
        # images); copies, so that no two state leaves alias one (donated) buffer
        copy = lambda critic: jax.tree_util.tree_map(jnp.copy, critic[0]["conv"])  # noqa: E731
        new = {"actor": {**state.actor, "conv": copy(state.critic)}}
        if hasattr(state, "actor_target"):
            new["actor_target"] = {**state.actor_target, "conv": copy(state.critic_target)}
        return state._replace(**new)

    def actor_sample(self, state, actor, obs, key):
        """``(action, log_prob, running)`` for the actor's loss: the reparameterised sample of
        ``actor`` (as :meth:`actor_in_loss` sees it), with ``actor_norm batchrenorm`` in batch
        renormalisation's train mode (``running``: the new statistics; None without it)."""
        renorm = self.renorm_mode(state, actor=True)
        out = nets.sample_action(self.actor_in_loss(actor), obs, key, **self._policy_kw(),
                                 train_encoder=not self.shared_encoder, renorm=renorm)
        return out if renorm is not None else (*out, None)

    def mean_action(self, actor):
        """``obs -> tanh(mean)`` in the action box: the deterministic action of the
        tanh-Gaussian ``actor`` being trained (as its loss sees it), for the CAPS terms
        (batch renormalisation in eval mode: s, s' and s + n see the same statistics)."""
        return lambda obs: nets.deterministic_action(self.actor_in_loss(actor), obs,
                                                     **self._policy_kw())

    def smoothness_penalty(self, mean_action, obs, next_obs, key):
        """The CAPS terms of the actor's loss (Mysore et al. 2021), 0.0 when both are off
        (then nothing is compiled in): caps_temporal * E ||mu(s) - mu(s')|| + caps_spatial *
        E ||mu(s) - mu(s + n)||, n ~ N(0, caps_sigma^2) on the observation entries (the first
        ``obs_dim`` features: RAC-SAC's beta is not perturbed; with ``obs_norm`` in normalised
        units, as the actor reads them). ``mean_action(obs)``: the
        deterministic action of the actor being trained; distances in units of the action
        half-range, sqrt(sum d^2 + CAPS_EPS)."""
        cfg = self.cfg
        if not (cfg.caps_temporal or cfg.caps_spatial):
            return 0.0
        half = self.bounds[1]
        here = mean_action(obs) / half
        dist = lambda other: jnp.mean(jnp.sqrt(  # noqa: E731
            jnp.sum(jnp.square(here - other / half), axis=-1) + CAPS_EPS))
        total = 0.0
        if cfg.caps_temporal:
            total = total + cfg.caps_temporal * dist(mean_action(next_obs))
        if cfg.caps_spatial:
            d = self.obs_dim
            noise = cfg.caps_sigma * jax.random.normal(jax.random.fold_in(key, CAPS_STREAM),
                                                       obs[..., :d].shape)
            noisy = jnp.concatenate([obs[..., :d] + noise, obs[..., d:]], axis=-1)
            total = total + cfg.caps_spatial * dist(mean_action(noisy))
        return total

    # --- observation normalisation (obs_norm) -----------------------------------------------
    def start_obs_stats(self, state):
        """``state`` with empty :class:`ObsStats` when ``obs_norm`` is on (unchanged, its
        ``obs_stats`` None, otherwise: the paper's state and checkpoints)."""
        if not self.cfg.obs_norm:
            return state
        d = self.obs_dim
        return state._replace(obs_stats=ObsStats(jnp.zeros((), jnp.float32),
                                                 jnp.zeros((d,), jnp.float32),
                                                 jnp.ones((d,), jnp.float32)))

    def _train_step(self, state, batch: Batch, phase: int | None = None):
        """``_step`` on the batch as the networks read it: with ``obs_norm``, the statistics
        first take in this batch's observations, then obs and next_obs are normalised."""
        if self.cfg.obs_norm:
            stats = merge_obs_stats(state.obs_stats, batch.obs)
            state = state._replace(obs_stats=stats)
            batch = batch._replace(obs=normalize_obs(stats, batch.obs),
                                   next_obs=normalize_obs(stats, batch.next_obs))
        return self._step(state, batch, phase=phase)

    # --- CrossQ's pieces: batch renormalisation, no target networks ------------------------
    def renorm_mode(self, state, actor: bool = False):
        """Batch renormalisation's train mode for this update of the critics (``actor``: of
        the actor), None without it. Both count the warm-up in critic updates."""
        if not (self.actor_batch_renorm if actor else self.batch_renorm):
            return None
        return nets.RenormTrain(state.step, self.cfg.renorm_momentum, self.cfg.renorm_warmup)

    @staticmethod
    def with_running_stats(critic, running):
        """The trained critics with the running statistics of their train-mode pass (a tuple
        of trees, or one stacked tree for ensembles); unchanged when ``running`` is None."""
        if running is None:
            return critic
        if isinstance(critic, tuple):
            return tuple(nets.with_running_stats(c, r) for c, r in zip(critic, running))
        return nets.with_running_stats(critic, running)

    def target_copy(self, net):
        """A target network's first value: a copy of ``net``, or None without target networks."""
        return jax.tree_util.tree_map(jnp.copy, net) if self.target_networks else None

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
    def step(self, state, batch: Batch, donate: bool = False, phase: int | None = None):
        """One update: ``(state, batch) -> (state, metrics)``, jitted.

        ``donate=True`` lets the update reuse ``state``'s memory: faster, but ``state`` must
        not be used afterwards. ``phase``: the number of updates ``state`` has had (its
        ``step``), if the caller knows it without asking the device, as the trainer does.
        Then the delayed actor step is compiled in or out (one program per position in the
        policy-delay cycle) instead of being chosen by ``lax.cond`` on the device, which
        spares copying every untouched array through the conditional (1.07x more at the
        Humanoid shape, benchmarks/learner_ab.py). A wrong ``phase`` puts the actor steps on
        the wrong iterations."""
        if phase is None:
            return self._single[donate](state, batch, self._one)
        slot = (bool(donate), int(phase) % self.cfg.policy_delay)
        if slot not in self._phased:
            fn = lambda state, batch, p=slot[1]: self._train_step(  # noqa: E731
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
        if phase is None:
            return state.step % self.cfg.policy_delay == 0
        return phase % self.cfg.policy_delay == 0

    @staticmethod
    def branch(pred, true_fn, false_fn, *operands):
        """``lax.cond``, or just the chosen function when ``pred`` is a Python bool."""
        if isinstance(pred, bool):
            return (true_fn if pred else false_fn)(*operands)
        return jax.lax.cond(pred, true_fn, false_fn, *operands)

    def host_act(self, actor_params, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exploration actions computed in numpy on the host (``actor_params``: numpy arrays).
        The trainer acts this way so that env stepping runs while the device computes the
        update: on XLA's CPU backend a jitted act call would queue behind the in-flight update.
        Default: the tanh-Gaussian policy of DSAC and SAC."""
        c = self.cfg
        out = nets.mlp_numpy(actor_params, obs, c.activation)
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
                    log_std_min=c.log_std_min, log_std_max=c.log_std_max)

    @staticmethod
    def skipped(names: tuple[str, ...]) -> dict:
        nan = jnp.full((), jnp.nan, jnp.float32)
        return {k: nan for k in names}
