"""Networks as plain pytrees: an MLP is a list of ``{"w", "b"}`` layers.

Plain pytrees keep the update readable (no module system between you and the maths), make
stacking the twin critics a ``tree_map(jnp.stack)``, and serialise as named arrays.

* Value distribution (critic): ``[obs, act] -> (Q, sigma)``, sigma = softplus(raw) (spec 1).
* Policy: ``obs -> (mean, log_std)`` of a Gaussian on the pre-tanh action u, log_std clamped.
  The action is ``a = center + half_range * tanh(u)``; its log-density includes the tanh and
  the rescaling Jacobians, so it is a true density over the action box.

Image observations (uint8, height x width x channels) go through a conv encoder first: a
network is then ``{"conv": [...], "mlp": [...]}`` and :func:`embed` turns the pixels into the
flat features the MLP reads (see :func:`conv_encoder`). Flat-observation networks stay plain
lists, so their parameters and checkpoints are unchanged.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
# at import, with JAX's: imported by the first host action instead, it lengthened the run's
# first iteration (benchmarks/startup.py)
from .policy import runtime
from .config.schema import CONV_KERNELS, CONV_STRIDES, conv_output_shape
from .policy.runtime import LAYER_NORM_EPS, conv_features, is_residual

Params = list  # list of {"w": (in, out), "b": (out,)}

_SQRT_HALF = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


@jax.custom_jvp
def gelu(x: jax.Array) -> jax.Array:
    """The exact GELU x Phi(x), written as torch.nn.GELU computes it (the authors' networks
    use it): 0.5 x (1 + erf(x / sqrt 2)).

    Its derivative Phi(x) + x phi(x) is given in closed form (below), so under ``jax.grad``
    the forward pass computes it once, fused with the activation, and the backward pass is
    one multiply. Against ``jax.nn.gelu(approximate=False)`` (erfc form, derivative by
    autodiff), in interleaved rounds (``python benchmarks/learner_ab.py``, its ``gelu-erfc``
    row; 2-core Xeon): 1.10x the DSAC-T update at the Humanoid shape, 1.07x at
    HalfCheetah's. Values differ from the erfc form by at most 1e-6 (rounding), derivatives
    by 2.4e-7; the numpy runtime and the ONNX export compute this same form."""
    return x * _normal_cdf(x)


def _normal_cdf(x):
    return 0.5 * (1.0 + jax.lax.erf(x * _SQRT_HALF))


@gelu.defjvp
def _gelu_jvp(primals, tangents):
    # the same expression as gelu's, so a forward pass gives the same values under jax.grad
    (x,), (dx,) = primals, tangents
    cdf = _normal_cdf(x)
    return x * cdf, (cdf + x * _INV_SQRT_2PI * jnp.exp(-0.5 * x * x)) * dx


_ACTIVATIONS: dict[str, Callable] = {
    "gelu": gelu,
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "elu": jax.nn.elu,
}
_LOG_2 = math.log(2.0)


def mlp_numpy(params: Params, x: np.ndarray, activation: str = "gelu",
              strides: Sequence[int] = CONV_STRIDES) -> np.ndarray:
    """The same network in numpy, for acting on the host while the device runs an update:
    the deployment runtime's forward pass (:func:`dsact.policy.runtime.forward`, its activations),
    after its conv encoder for image networks."""
    act = runtime.ACTIVATIONS[activation]
    x, params = embed_numpy(params, x, strides)
    if is_residual(params):
        return runtime.forward(x, [params[0], params[-1]], act, params[1:-1])
    return runtime.forward(x, params, act)


def uniform_init(key: jax.Array, shape: tuple[int, ...], bound: float) -> jax.Array:
    """``jax.random.uniform(key, shape, float32, -bound, bound)``, the same numbers, drawn as a
    flat vector of the next power of two and cut on the host: JAX compiles one program per
    shape it draws, 0.3-3 CPU-s each on the 2-core dev machine (a (3, 3, 3, 8) kernel 2.8 s,
    its flat 216 draw 0.3 s), so every layer of every new size paid a compilation; buckets
    share a handful. The counter-based threefry (``jax_threefry_partitionable``, JAX's default)
    gives element i the same bits whatever the shape; without it, and inside a traced function
    (one program either way), the direct draw is used."""
    if not jax.config.jax_threefry_partitionable or isinstance(key, jax.core.Tracer):
        return jax.random.uniform(key, shape, jnp.float32, -bound, bound)
    n = math.prod(shape)
    flat = jax.random.uniform(key, (1 << max(0, n - 1).bit_length(),), jnp.float32, -bound, bound)
    return jnp.asarray(np.asarray(flat)[:n].reshape(shape))


def init_mlp(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False,
             batch_renorm: bool = False) -> Params:
    """Layers for ``sizes = [in, h1, ..., out]``, initialised as torch.nn.Linear does
    (weights and biases ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in))). ``layer_norm``: each hidden
    layer also gets a LayerNorm's scale (ones) and shift (zeros), ``ln_scale``/``ln_bias``;
    ``batch_renorm``: CrossQ's batch renormalisation of the input (``in_*`` on the first
    layer) and of each hidden layer's activation (``bn_*``), see :func:`batch_renorm`. The
    weights are drawn from the same keys either way."""
    layers = []
    for k, (n_in, n_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        kw, kb = jax.random.split(k)
        bound = 1.0 / math.sqrt(n_in)
        layers.append({
            "w": uniform_init(kw, (n_in, n_out), bound),
            "b": uniform_init(kb, (n_out,), bound),
        })
    if layer_norm:
        for layer in layers[:-1]:
            n = layer["b"].shape[0]
            layer.update(ln_scale=_filled(n, 1.0), ln_bias=_filled(n, 0.0))
    if batch_renorm:
        layers[0].update(_renorm_init("in_", sizes[0]))
        for layer in layers[:-1]:
            layer.update(_renorm_init("bn_", layer["b"].shape[0]))
    return layers


def zero_mean_head(params: Params, n_mean: int) -> Params:
    """``params`` with the last layer's first ``n_mean`` outputs (the Gaussian's mean) given
    zero weights and biases: the network's mean is 0 for every input (an MLP, a residual
    network, or an image network's ``{"conv", "mlp"}``)."""
    if isinstance(params, dict):
        return {**params, "mlp": zero_mean_head(params["mlp"], n_mean)}
    last = dict(params[-1])
    last["w"] = last["w"].at[:, :n_mean].set(0.0)
    last["b"] = last["b"].at[:n_mean].set(0.0)
    return [*params[:-1], last]


# --- batch renormalisation (the critics' critic_norm batchrenorm) ---------------------------

#: CrossQ's batch renormalisation (Ioffe 2017, as Bhatt et al. 2024 use it): the variance
#: epsilon and the bounds of the correction factors r and d after the warm-up.
RENORM_EPS = 1e-3
RENORM_R_MAX = 3.0
RENORM_D_MAX = 5.0


class RenormTrain(NamedTuple):
    """Batch renormalisation in train mode: normalise by the batch's statistics, corrected
    towards the running ones by r and d once ``step >= warmup`` (before that, plain batch
    normalisation); the running statistics move by ``momentum``. Without it (eval mode) a
    layer normalises by its running statistics."""
    step: jax.Array
    momentum: float
    warmup: int


def _filled(n: int, value: float) -> jax.Array:
    """A new float32 vector of ``n`` ``value``s, built on the host (``jnp.ones`` compiles a
    program per size); a new buffer each call, never one shared by two leaves (a donated state
    may hold no alias)."""
    return jnp.asarray(np.full(n, value, np.float32))


def _renorm_init(prefix: str, n: int) -> dict:
    return {prefix + "scale": _filled(n, 1.0), prefix + "bias": _filled(n, 0.0),
            prefix + "mean": _filled(n, 0.0), prefix + "var": _filled(n, 1.0)}


def batch_renorm(x: jax.Array, layer: dict, prefix: str, mode: RenormTrain | None):
    """``(y, running)``: ``layer``'s batch renormalisation of ``x`` (B, n) and, in train mode,
    its new running ``{mean, var}`` (empty in eval mode).

    Train: y = scale ((x - mu_B) / s_B r + d) + bias with s_B = sqrt(var_B + eps),
    r = clip(s_B / s, 1/3, 3), d = clip((mu_B - mu) / s, -5, 5), s = sqrt(var + eps) of the
    running statistics; r and d are constants to the gradient (stop-gradient), mu_B and s_B
    are not (as in batch normalisation). Eval: y = scale (x - mu) / s + bias. Running
    statistics: mu <- m mu + (1 - m) mu_B, var <- m var + (1 - m) var_B (the biased batch
    variance). The running statistics ride in the parameter tree, so the twin tuple, the
    ensembles' vmap, Polyak targets and checkpoints carry them with no code of their own;
    the loss reads them only through stop-gradient, so their gradients are zero and Adam
    leaves them exactly as they are (tests/test_batch_renorm.py); the update then writes the
    new ones."""
    sg = jax.lax.stop_gradient
    mean, var = layer[prefix + "mean"], layer[prefix + "var"]
    scale, bias = layer[prefix + "scale"], layer[prefix + "bias"]
    if mode is None:
        return (x - sg(mean)) * jax.lax.rsqrt(sg(var) + RENORM_EPS) * scale + bias, {}
    axes = tuple(range(x.ndim - 1))
    mu_b, var_b = jnp.mean(x, axis=axes), jnp.var(x, axis=axes)
    s_b = jnp.sqrt(var_b + RENORM_EPS)
    s = jnp.sqrt(sg(var) + RENORM_EPS)
    warm = mode.step >= mode.warmup
    r = jnp.where(warm, jnp.clip(sg(s_b) / s, 1.0 / RENORM_R_MAX, RENORM_R_MAX), 1.0)
    d = jnp.where(warm, jnp.clip((sg(mu_b) - sg(mean)) / s, -RENORM_D_MAX, RENORM_D_MAX), 0.0)
    y = ((x - mu_b) / s_b * sg(r) + sg(d)) * scale + bias
    m = mode.momentum
    return y, {prefix + "mean": m * sg(mean) + (1.0 - m) * sg(mu_b),
               prefix + "var": m * sg(var) + (1.0 - m) * sg(var_b)}


def with_running_stats(params: Params, running: Sequence[dict]) -> Params:
    """``params`` with the running statistics :func:`mlp` returned in train mode (an image
    network's: in its MLP after the encoder)."""
    if isinstance(params, dict):
        return {**params, "mlp": with_running_stats(params["mlp"], running)}
    return [{**layer, **new} for layer, new in zip(params, running)]


def fold_batch_renorm(params: Params) -> Params:
    """The plain MLP (``w``, ``b`` only) that computes what ``params`` computes in eval mode:
    eval-mode renormalisation is the affine map x g + c, g = scale / sqrt(var + eps),
    c = bias - mean g, so the input's (``in_*``) goes into the first layer and each hidden
    activation's (``bn_*``) into the next one: (x g + c) W + b = x (g W) + (c W + b). Saved,
    exported and host-acting actors of ``actor_norm batchrenorm`` are this MLP."""
    def affine(layer, prefix):
        g = layer[prefix + "scale"] * jax.lax.rsqrt(layer[prefix + "var"] + RENORM_EPS)
        return g, layer[prefix + "bias"] - layer[prefix + "mean"] * g

    def into(layer, g, c):
        return {"w": g[:, None] * layer["w"], "b": layer["b"] + c @ layer["w"]}

    out = [{"w": layer["w"], "b": layer["b"]} for layer in params]
    if "in_mean" in params[0]:
        out[0] = into(out[0], *affine(params[0], "in_"))
    for i, layer in enumerate(params[:-1]):
        if "bn_mean" in layer:
            out[i + 1] = into(out[i + 1], *affine(layer, "bn_"))
    return out


def layer_norm(h: jax.Array, scale: jax.Array, bias: jax.Array) -> jax.Array:
    """LayerNorm over the last axis: (h - mean) / sqrt(var + eps) * scale + bias, with the
    biased variance (as torch and flax)."""
    mean = jnp.mean(h, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(h - mean), axis=-1, keepdims=True)
    return (h - mean) * jax.lax.rsqrt(var + LAYER_NORM_EPS) * scale + bias


def init_residual(key: jax.Array, n_in: int, width: int, blocks: int, n_out: int) -> Params:
    """SimBa's network (Lee et al., ICLR 2025) as a list of layers: a linear embedding
    ``n_in -> width``; ``blocks`` pre-LayerNorm residual blocks, each ``h + W2 act(W1 LN(h)
    + b1) + b2`` with an inner width of ``4 * width`` (``ln_scale``, ``ln_bias``, ``w1``,
    ``b1``, ``w2``, ``b2``); a final LayerNorm (``ln_scale``, ``ln_bias`` only); the output
    layer ``width -> n_out``. Weights as :func:`init_mlp` draws them (torch.nn.Linear's);
    :func:`mlp` applies it (it knows the blocks by their ``w1``)."""
    k_in, k_blocks, k_out = jax.random.split(key, 3)
    layers = [init_mlp(k_in, [n_in, width])[0]]
    for k in jax.random.split(k_blocks, blocks):
        (l1, l2) = init_mlp(k, [width, 4 * width, width])
        layers.append({"ln_scale": jnp.ones((width,), jnp.float32),
                       "ln_bias": jnp.zeros((width,), jnp.float32),
                       "w1": l1["w"], "b1": l1["b"], "w2": l2["w"], "b2": l2["b"]})
    layers.append({"ln_scale": jnp.ones((width,), jnp.float32),
                   "ln_bias": jnp.zeros((width,), jnp.float32)})
    layers.append(init_mlp(k_out, [width, n_out])[0])
    return layers


def _residual(params: Params, x: jax.Array, act) -> jax.Array:
    h = x @ params[0]["w"] + params[0]["b"]
    for block in params[1:-2]:
        inner = act(layer_norm(h, block["ln_scale"], block["ln_bias"]) @ block["w1"] + block["b1"])
        h = h + inner @ block["w2"] + block["b2"]
    h = layer_norm(h, params[-2]["ln_scale"], params[-2]["ln_bias"])
    return h @ params[-1]["w"] + params[-1]["b"]


def mlp(params: Params, x: jax.Array, activation: str = "gelu",
        renorm: RenormTrain | None = None):
    """Apply the MLP; no activation after the last layer. A hidden layer that has
    ``ln_scale``/``ln_bias`` (:func:`init_mlp` with ``layer_norm``) normalises its affine
    output before the activation (the critics' ``critic_norm layernorm``); one with ``bn_*``
    renormalises its activation, and ``in_*`` on the first layer its input (CrossQ's layout,
    ``critic_norm batchrenorm``, :func:`batch_renorm`). The layers of :func:`init_residual`
    are applied as SimBa's residual network (``critic_network`` / ``actor_network simba``).
    ``renorm``: batch renormalisation in train mode; then the result is ``(out, running)``,
    the new running statistics per layer for :func:`with_running_stats`."""
    act = _ACTIVATIONS[activation]
    if is_residual(params):
        return _residual(params, x, act)
    running = [{} for _ in params]
    if "in_mean" in params[0]:
        x, running[0] = batch_renorm(x, params[0], "in_", renorm)
    for i, layer in enumerate(params[:-1]):
        h = x @ layer["w"] + layer["b"]
        if "ln_scale" in layer:
            h = layer_norm(h, layer["ln_scale"], layer["ln_bias"])
        x = act(h)
        if "bn_mean" in layer:
            x, new = batch_renorm(x, layer, "bn_", renorm)
            running[i] = {**running[i], **new}
    out = x @ params[-1]["w"] + params[-1]["b"]
    return out if renorm is None else (out, running)


# --- the conv encoder for image observations ------------------------------------------------

PIXEL_SCALE = 1.0 / 255.0  # uint8 pixels -> [0, 1], inside the network


def embedding_size(obs_shape, channels, kernels=CONV_KERNELS, strides=CONV_STRIDES) -> int:
    return int(np.prod(conv_output_shape(obs_shape, channels, kernels, strides)))


def init_conv(key: jax.Array, in_channels: int, channels: Sequence[int],
              kernels: Sequence[int] = CONV_KERNELS) -> Params:
    """Conv layers ``{"w": (k, k, in, out) HWIO, "b": (out,)}``, initialised as torch's
    Conv2d (U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in = k * k * in)."""
    if len(channels) != len(kernels):
        raise ValueError(f"the encoder has {len(kernels)} kernel sizes but {len(channels)}"
                         f" channel counts {list(channels)}")
    layers, n_in = [], in_channels
    for k, (n_out, ksize) in zip(jax.random.split(key, len(kernels)), zip(channels, kernels)):
        kw, kb = jax.random.split(k)
        bound = 1.0 / math.sqrt(ksize * ksize * n_in)
        layers.append({
            "w": uniform_init(kw, (ksize, ksize, n_in, n_out), bound),
            "b": uniform_init(kb, (n_out,), bound),
        })
        n_in = n_out
    return layers


def conv_encoder(layers: Params, obs: jax.Array, strides=CONV_STRIDES,
                 trained: bool = False) -> jax.Array:
    """Pixels (..., H, W, C), uint8 values (any dtype) -> features (..., embedding): each conv
    ('valid' padding) followed by ReLU, as the authors' CNN, then flattened; NHWC.

    Two formulations of the same function, chosen by measurement on XLA:CPU
    (``benchmarks/conv_layout.py``, batch 256): ``lax.conv`` for forward-only uses (targets,
    acting, the critics inside the actor's loss), and, where the encoder is ``trained``
    (differentiated), im2col -- k*k strided slices and one matmul a layer -- whose backward
    is matmuls too: 0.67x lax.conv's forward + backward time, though 1.83x its forward alone
    (the whole DSAC-T update: 1.33x faster than lax.conv everywhere). NCHW was no faster than
    NHWC (1.02x forward, 1.00x forward + backward) and needs transposes."""
    if len(strides) != len(layers):
        raise ValueError(f"{len(layers)} conv layers but {len(strides)} strides {list(strides)}")
    lead = obs.shape[:-3]
    x = obs.reshape((-1, *obs.shape[-3:])).astype(jnp.float32) * PIXEL_SCALE
    for layer, s in zip(layers, strides):
        w = layer["w"]
        if trained:
            x = _patches(x, w.shape[0], s) @ w.reshape(-1, w.shape[-1])
        else:
            x = jax.lax.conv_general_dilated(x, w, (s, s), "VALID",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC"))
        x = jax.nn.relu(x + layer["b"])
    return x.reshape((*lead, -1))


def _patches(x: jax.Array, k: int, s: int) -> jax.Array:
    """(n, h, w, c) -> (n, oh, ow, k*k*c) 'valid' patches, in the HWIO order of the weights."""
    _, h, w, _ = x.shape
    oh, ow = (h - k) // s + 1, (w - k) // s + 1
    return jnp.concatenate([x[:, i:i + s * (oh - 1) + 1:s, j:j + s * (ow - 1) + 1:s, :]
                            for i in range(k) for j in range(k)], axis=-1)


def embed(params, obs: jax.Array, train_encoder: bool = False, strides=CONV_STRIDES):
    """``(features, mlp_layers)`` of a network: the conv features of image observations, or
    the flat observation itself. ``train_encoder``: the caller differentiates the encoder (the
    formulation with the faster backward, see :func:`conv_encoder`; same values).
    ``strides``: the encoder's (``conv_strides``; its kernels are its weights' shapes)."""
    if isinstance(params, dict):
        return (conv_encoder(params["conv"], obs, strides, trained=train_encoder),
                params["mlp"])
    return obs, params


def conv_encoder_numpy(layers, obs: np.ndarray, strides=CONV_STRIDES) -> np.ndarray:
    """:func:`conv_encoder` in numpy, for host acting: the deployment runtime's encoder."""
    x = np.reshape(obs, (-1, *np.shape(obs)[-3:]))
    conv = [(np.asarray(l["w"], np.float32), np.asarray(l["b"], np.float32)) for l in layers]
    return conv_features(x, conv, strides).reshape((*np.shape(obs)[:-3], -1))


def embed_numpy(params, obs: np.ndarray, strides=CONV_STRIDES):
    if isinstance(params, dict):
        return conv_encoder_numpy(params["conv"], obs, strides), params["mlp"]
    return obs, params


# --- value distribution ----------------------------------------------------------------------

def critic_apply(params: Params, obs: jax.Array, act: jax.Array, activation: str = "gelu",
                 train_encoder: bool = False, strides=CONV_STRIDES):
    """Z(s, a) = N(Q, sigma^2): returns ``(Q, sigma)``, each of shape ``act.shape[:-1]``."""
    x, layers = embed(params, obs, train_encoder, strides)
    out = mlp(layers, jnp.concatenate([x, act], axis=-1), activation)
    return out[..., 0], jax.nn.softplus(out[..., 1])


def critics_apply(critics, obs, act, activation: str = "gelu", train_encoder: bool = False,
                  strides=CONV_STRIDES):
    """All critics (a tuple of parameter trees, see ``algos.base.init_critics``):
    ``(Q, sigma)`` of shape (n, B)."""
    outs = [critic_apply(p, obs, act, activation, train_encoder, strides) for p in critics]
    return jnp.stack([o[0] for o in outs]), jnp.stack([o[1] for o in outs])


def critics_apply_train(critics, obs, act, activation: str, renorm: RenormTrain,
                        strides=CONV_STRIDES):
    """:func:`critics_apply` with batch renormalisation in train mode: ``((Q, sigma),
    running)``, ``running`` a tuple of each critic's new statistics (:func:`with_running_stats`;
    on images the MLP after the encoder is renormalised, the encoder trained as it is)."""
    outs = [renorm_head(p, obs, act, activation, renorm, strides) for p in critics]
    q = jnp.stack([o[..., 0] for o, _ in outs])
    sigma = jnp.stack([jax.nn.softplus(o[..., 1]) for o, _ in outs])
    return (q, sigma), tuple(r for _, r in outs)


def renorm_head(params, obs, act, activation: str, renorm: RenormTrain, strides=CONV_STRIDES):
    """``(outputs, running)``: the network on (s, a) (``act`` None: on s) with batch
    renormalisation in train mode, the encoder (images) trained."""
    x, layers = embed(params, obs, True, strides)
    return mlp(layers, x if act is None else jnp.concatenate([x, act], axis=-1), activation,
               renorm)


# --- tanh-Gaussian policy --------------------------------------------------------------------

def policy_apply(params: Params, obs, activation: str, log_std_min: float, log_std_max: float,
                 train_encoder: bool = False, renorm: RenormTrain | None = None,
                 strides=CONV_STRIDES):
    """``(mean, log_std)`` of the pre-tanh Gaussian; log_std clamped to [min, max].
    ``renorm``: the actor's batch renormalisation in train mode (``actor_norm``); then
    ``(mean, log_std, running)``, as :func:`mlp` returns the running statistics."""
    x, layers = embed(params, obs, train_encoder, strides)
    out, running = (mlp(layers, x, activation), None) if renorm is None else mlp(
        layers, x, activation, renorm)
    mean, log_std = jnp.split(out, 2, axis=-1)
    log_std = jnp.clip(log_std, log_std_min, log_std_max)
    return (mean, log_std) if renorm is None else (mean, log_std, running)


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


def sample_action(params, obs, key, bounds, activation, log_std_min, log_std_max,
                  train_encoder: bool = False, renorm: RenormTrain | None = None,
                  strides=CONV_STRIDES):
    """Reparameterised sample: returns ``(action, log_prob)``; gradients flow through both.
    ``renorm`` (train-mode batch renormalisation): ``(action, log_prob, running)``."""
    center, half_range = bounds
    out = policy_apply(params, obs, activation, log_std_min, log_std_max, train_encoder, renorm,
                       strides)
    mean, log_std = out[:2]
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    sample = squash(u, center, half_range), tanh_gaussian_log_prob(u, mean, log_std, half_range)
    return sample if renorm is None else (*sample, out[2])


def deterministic_action(params, obs, bounds, activation, log_std_min, log_std_max,
                         strides=CONV_STRIDES):
    """The evaluation action tanh(mean), rescaled to the bounds."""
    center, half_range = bounds
    mean, _ = policy_apply(params, obs, activation, log_std_min, log_std_max, strides=strides)
    return squash(mean, center, half_range)


# --- plain Q-functions and deterministic policies (baselines) ------------------------------

def q_values(critics, obs, act, activation: str = "gelu", train_encoder: bool = False,
             strides=CONV_STRIDES) -> jax.Array:
    """Q(s, a) of each critic: (n, B). ``critics``: a tuple of parameter trees (run one
    after another) or, for large ensembles, one tree stacked on a leading axis (run as
    ``vmap``); see ``algos.base.init_critics``."""
    def one(p):
        x, layers = embed(p, obs, train_encoder, strides)
        return mlp(layers, jnp.concatenate([x, act], axis=-1), activation)[..., 0]
    if isinstance(critics, tuple):
        return jnp.stack([one(p) for p in critics])
    return jax.vmap(one)(critics)


def q_values_train(critics, obs, act, activation: str, renorm: RenormTrain,
                   strides=CONV_STRIDES):
    """:func:`q_values` with batch renormalisation in train mode: ``(Q, running)``,
    ``running`` each critic's new statistics (stacked for ensembles)."""
    def one(p):
        out, running = renorm_head(p, obs, act, activation, renorm, strides)
        return out[..., 0], running
    if isinstance(critics, tuple):
        outs = [one(p) for p in critics]
        return jnp.stack([q for q, _ in outs]), tuple(r for _, r in outs)
    return jax.vmap(one)(critics)


def deterministic_policy(params: Params, obs, bounds, activation: str,
                         train_encoder: bool = False, strides=CONV_STRIDES) -> jax.Array:
    """TD3/DDPG's policy: a = center + half_range * tanh(mlp(s))."""
    center, half_range = bounds
    x, layers = embed(params, obs, train_encoder, strides)
    return squash(mlp(layers, x, activation), center, half_range)
