"""Networks as plain pytrees: an MLP is a list of ``{"w", "b"}`` layers.

Plain pytrees keep the update readable (no module system between you and the maths), make
stacking the twin critics a ``tree_map(jnp.stack)``, and serialise as named arrays.

* Value distribution (critic): ``[obs, act] -> (Q, sigma)``, sigma = softplus(raw) (spec 1).
* Policy: ``obs -> (mean, log_std)`` of a Gaussian on the pre-tanh action u, log_std clamped.
  The action is ``a = center + half_range * tanh(u)``; its log-density includes the tanh and
  the rescaling Jacobians, so it is a true density over the action box.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

Params = list  # list of {"w": (in, out), "b": (out,)}

_ACTIVATIONS: dict[str, Callable] = {
    # Exact (erf) GELU, as torch.nn.GELU, which the authors' networks use.
    "gelu": lambda x: jax.nn.gelu(x, approximate=False),
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "elu": jax.nn.elu,
}
_LOG_2 = math.log(2.0)


def _np_gelu(x):
    from scipy.special import erf
    return 0.5 * x * (1.0 + erf(x * np.float32(1.0 / math.sqrt(2.0))))


_NP_ACTIVATIONS: dict[str, Callable] = {
    "gelu": _np_gelu,
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
}


def mlp_numpy(params: Params, x: np.ndarray, activation: str = "gelu") -> np.ndarray:
    """The same MLP in numpy, for acting on the host while the device runs an update."""
    act = _NP_ACTIVATIONS[activation]
    for layer in params[:-1]:
        x = act(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def init_mlp(key: jax.Array, sizes: Sequence[int]) -> Params:
    """Layers for ``sizes = [in, h1, ..., out]``, initialised as torch.nn.Linear does
    (weights and biases ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)))."""
    layers = []
    for k, (n_in, n_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        kw, kb = jax.random.split(k)
        bound = 1.0 / math.sqrt(n_in)
        layers.append({
            "w": jax.random.uniform(kw, (n_in, n_out), jnp.float32, -bound, bound),
            "b": jax.random.uniform(kb, (n_out,), jnp.float32, -bound, bound),
        })
    return layers


def mlp(params: Params, x: jax.Array, activation: str = "gelu") -> jax.Array:
    """Apply the MLP; no activation after the last layer."""
    act = _ACTIVATIONS[activation]
    for layer in params[:-1]:
        x = act(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


# --- value distribution ----------------------------------------------------------------------

def critic_apply(params: Params, obs: jax.Array, act: jax.Array, activation: str = "gelu"):
    """Z(s, a) = N(Q, sigma^2): returns ``(Q, sigma)``, each of shape ``obs.shape[:-1]``."""
    out = mlp(params, jnp.concatenate([obs, act], axis=-1), activation)
    return out[..., 0], jax.nn.softplus(out[..., 1])


def critics_apply(critics, obs, act, activation: str = "gelu"):
    """All critics (a tuple of parameter trees, see ``algos.base.init_critics``):
    ``(Q, sigma)`` of shape (n, B)."""
    outs = [critic_apply(p, obs, act, activation) for p in critics]
    return jnp.stack([o[0] for o in outs]), jnp.stack([o[1] for o in outs])


# --- tanh-Gaussian policy --------------------------------------------------------------------

def policy_apply(params: Params, obs, activation: str, log_std_min: float, log_std_max: float):
    """``(mean, log_std)`` of the pre-tanh Gaussian; log_std clamped to [min, max]."""
    out = mlp(params, obs, activation)
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, log_std_min, log_std_max)


def log_one_minus_tanh_sq(u: jax.Array) -> jax.Array:
    """log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)): finite for any u, even where
    tanh(u) rounds to +-1 (the naive form is -inf there)."""
    return 2.0 * (_LOG_2 - u - jax.nn.softplus(-2.0 * u))


def tanh_gaussian_log_prob(u, mean, log_std, half_range) -> jax.Array:
    """log density of ``a = center + half_range * tanh(u)`` with u ~ N(mean, exp(log_std)^2),
    summed over action dimensions (change of variables)."""
    z = (u - mean) * jnp.exp(-log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    return jnp.sum(gauss - log_one_minus_tanh_sq(u) - jnp.log(half_range), axis=-1)


def squash(u, center, half_range):
    """Pre-tanh u -> action inside the box [center - half_range, center + half_range]."""
    return center + half_range * jnp.tanh(u)


def sample_action(params, obs, key, bounds, activation, log_std_min, log_std_max):
    """Reparameterised sample: returns ``(action, log_prob)``; gradients flow through both."""
    center, half_range = bounds
    mean, log_std = policy_apply(params, obs, activation, log_std_min, log_std_max)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return squash(u, center, half_range), tanh_gaussian_log_prob(u, mean, log_std, half_range)


def deterministic_action(params, obs, bounds, activation, log_std_min, log_std_max):
    """The evaluation action tanh(mean), rescaled to the bounds."""
    center, half_range = bounds
    mean, _ = policy_apply(params, obs, activation, log_std_min, log_std_max)
    return squash(mean, center, half_range)


# --- plain Q-functions and deterministic policies (baselines) ------------------------------

def ensemble_apply(critics, x: jax.Array, activation: str = "gelu") -> jax.Array:
    """Every MLP of an ensemble on the same input: (n, B, out). ``critics``: a tuple of
    parameter trees (run one after another) or, for large ensembles, one tree stacked on a
    leading axis (run as ``vmap``); see ``algos.base.init_critics``."""
    if isinstance(critics, tuple):
        return jnp.stack([mlp(p, x, activation) for p in critics])
    return jax.vmap(lambda p: mlp(p, x, activation))(critics)


def q_values(critics, obs, act, activation: str = "gelu") -> jax.Array:
    """Q(s, a) of each critic: (n, B)."""
    return ensemble_apply(critics, jnp.concatenate([obs, act], axis=-1), activation)[..., 0]


def deterministic_policy(params: Params, obs, bounds, activation: str) -> jax.Array:
    """TD3/DDPG's policy: a = center + half_range * tanh(mlp(s))."""
    center, half_range = bounds
    return squash(mlp(params, obs, activation), center, half_range)
