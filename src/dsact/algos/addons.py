"""The optional features of the off-policy algorithms, each an add-on class that an algorithm
composes (:class:`~dsact.algos.base.OffPolicyAlgorithm` takes all four; each is inert, and
compiles to nothing, while its setting is off):

* :class:`SharedEncoder` -- ``encoder shared``: the actor acts with critic 1's conv encoder;
* :class:`Caps` -- ``caps_temporal`` / ``caps_spatial``: CAPS's smoothness terms in the actor's
  loss (Mysore et al. 2021);
* :class:`ObsNorm` -- ``obs_norm``: running observation statistics, folded into the policy;
* :class:`CrossQ` -- ``critic_norm`` / ``actor_norm batchrenorm`` and ``target_networks`` off:
  CrossQ's batch renormalisation without target networks (Bhatt et al. 2024).

Each reads the algorithm's ``cfg`` and the shapes set in its constructor (``obs_dim``,
``bounds``, ``image``, ``shared_encoder``, ``batch_renorm``, ``actor_batch_renorm``,
``target_networks``) and adds methods the losses call; none holds state of its own.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import networks as nets


# --- observation normalisation ---------------------------------------------------------------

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


class ObsNorm:
    """``obs_norm``: the update normalises its batch with running :class:`ObsStats` (in the
    state) before the losses see it, and ``policy_actor`` folds them into the actor's first
    layer, so whatever acts, saves or exports a policy reads raw observations."""

    def start_obs_stats(self, state):
        """``state`` with empty :class:`ObsStats` when ``obs_norm`` is on (unchanged, its
        ``obs_stats`` None, otherwise: the paper's state and checkpoints)."""
        if not self.cfg.obs_norm:
            return state
        d = self.obs_dim
        return state._replace(obs_stats=ObsStats(jnp.zeros((), jnp.float32),
                                                 jnp.zeros((d,), jnp.float32),
                                                 jnp.ones((d,), jnp.float32)))

    def normalised_batch(self, state, batch):
        """``(state, batch)`` with the statistics updated by this batch's observations and
        obs and next_obs normalised by them; unchanged without ``obs_norm``."""
        if not self.cfg.obs_norm:
            return state, batch
        stats = merge_obs_stats(state.obs_stats, batch.obs)
        return (state._replace(obs_stats=stats),
                batch._replace(obs=normalize_obs(stats, batch.obs),
                               next_obs=normalize_obs(stats, batch.next_obs)))


# --- CAPS -------------------------------------------------------------------------------------

#: Folded into the actor step's key for the CAPS spatial noise, so that the switch leaves the
#: other random draws as they were.
CAPS_STREAM = 0x0CA95

#: Inside the square root of the CAPS distances: a finite gradient where two actions are equal.
CAPS_EPS = 1e-8


class Caps:
    """CAPS's temporal and spatial smoothness terms of the actor's loss."""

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


# --- CrossQ's pieces -------------------------------------------------------------------------

class CrossQ:
    """Batch renormalisation in the critics (and the actor) and no target networks."""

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


# --- encoder sharing on images ---------------------------------------------------------------

class SharedEncoder:
    """On image observations, the actor may share critic 1's encoder (``encoder shared``)."""

    def _encoder_setting(self) -> bool:
        """Whether the actor shares critic 1's encoder (images only; the settings' checks are
        :func:`dsact.config.resolve.check_for_observations`)."""
        return self.image and self.cfg.encoder == "shared"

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
        if getattr(state, "actor_target", None) is not None:  # None: no target networks
            new["actor_target"] = {**state.actor_target, "conv": copy(state.critic_target)}
        return state._replace(**new)
