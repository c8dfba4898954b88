"""A numpy-only policy runtime for deployment: no JAX, no dsact internals, one file to copy.

``dsact export POLICY --format npz`` writes a policy as plain arrays (``layer_<i>_w``,
``layer_<i>_b``) and a JSON header (``meta_json``: activation, action bounds, observation size,
where it came from); :class:`NumpyPolicy` loads it and returns the deterministic action

    a = center + half_range * tanh(mlp(obs)[:act_dim])

(for image policies, ``obs`` -- (H, W, C) pixels, 0-255 -- goes through the conv encoder
first: ``conv_<i>_w`` (HWIO) / ``conv_<i>_b``, 'valid' padding, strides in the header, ReLU,
pixels scaled by 1/255; a residual actor, SimBa's network, has ``residual_<i>_<name>`` arrays:
its blocks ``h + W2 act(W1 LN(h) + b1) + b2`` and a final LayerNorm between the first and last
layer), which is the evaluation action of every dsact algorithm (the tanh-Gaussian mean for DSAC, SAC,
PPO and TRPO; the deterministic policy for TD3 and DDPG). Inputs an algorithm appends to the
observation with a fixed value (RAC-SAC's beta) are folded into the first layer's bias at
export, so the runtime sees the observation only. A categorical policy (a Discrete action
space; header ``n_actions``) returns ``argmax(mlp(obs)[:n_actions])``, the action's index,
and :meth:`NumpyPolicy.probabilities` the softmax to sample from. This module imports numpy and the standard
library, nothing else (tested with JAX hidden), so it runs on a robot's small CPU.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np

FORMAT = "dsact-policy-npz"


class PolicyFileError(ValueError):
    """A file the runtime cannot load as a policy; the message names the file and why."""


class ObservationError(ValueError):
    """An observation the policy must not act on (wrong shape, NaN or infinite values)."""

#: Observations larger than this in magnitude are refused (here and by the JAX policy) and
#: clipped to it by an ONNX export (a graph cannot raise): past it a network's float32
#: arithmetic can overflow into NaN actions, and no task observes such values (a sensor fault).
OBS_LIMIT = 1e6

#: 2: an optional conv encoder (image policies); 3: an optional residual actor; 4: a
#: categorical policy (``n_actions`` in the header; the action is an index). Files of an
#: older version read unchanged.
VERSION = 4
READS = (1, 2, 3, 4)
#: The variance epsilon of LayerNorm (torch's and flax's default; the networks' too).
LAYER_NORM_EPS = 1e-5

@functools.cache
def _exact_erf():
    """scipy's erf where scipy is installed (it is with dsact: training acts with it), else
    None (a numpy-only robot computer). Looked up on the first GELU, not at import: importing
    scipy.special costs ~0.3 CPU-s, paid by every command that never evaluates a GELU."""
    try:
        from scipy.special import erf
    except ImportError:
        return None
    return erf

# Abramowitz & Stegun 7.1.26: |erf error| <= 1.5e-7, enough for actions equal to the JAX
# policy's (exact erf) to 1e-5; vectorised numpy, unlike math.erf.
_P, _A = 0.3275911, (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def erf(x: np.ndarray) -> np.ndarray:
    """scipy's exact erf when scipy is importable, else :func:`approximate_erf`."""
    exact = _exact_erf()
    return exact(x) if exact is not None else approximate_erf(x)


def approximate_erf(x: np.ndarray) -> np.ndarray:
    """Abramowitz & Stegun 7.1.26, in numpy alone."""
    sign = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + _P * a)
    poly = t * (_A[0] + t * (_A[1] + t * (_A[2] + t * (_A[3] + t * _A[4]))))
    return sign * (1.0 - poly * np.exp(-a * a))


def gelu(x: np.ndarray) -> np.ndarray:
    """Exact (erf) GELU, as the training networks use."""
    return 0.5 * x * (1.0 + erf(x * (1.0 / math.sqrt(2.0))))


ACTIVATIONS = {
    "gelu": gelu,
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
}


def layer_norm(h: np.ndarray, scale: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """LayerNorm over the last axis, with the biased variance (as the networks)."""
    mean = h.mean(axis=-1, keepdims=True)
    var = ((h - mean) ** 2).mean(axis=-1, keepdims=True)
    return (h - mean) / np.sqrt(var + LAYER_NORM_EPS) * scale + bias


def residual_stream(h: np.ndarray, residual: list[dict[str, np.ndarray]], act) -> np.ndarray:
    """SimBa's residual blocks and final LayerNorm on the first layer's output ``h``: each
    block of ``residual[:-1]`` adds ``W2 act(W1 LN(h) + b1) + b2``, then ``residual[-1]``'s
    LayerNorm (the middle layers of dsact.networks.init_residual)."""
    for block in residual[:-1]:
        inner = act(layer_norm(h, block["ln_scale"], block["ln_bias"]) @ block["w1"]
                    + block["b1"])
        h = h + inner @ block["w2"] + block["b2"]
    return layer_norm(h, residual[-1]["ln_scale"], residual[-1]["ln_bias"])


def is_residual(layers) -> bool:
    """Whether a network's list of layers is SimBa's residual network (its second entry a
    block with ``w1``), else an MLP."""
    return len(layers) > 2 and "w1" in layers[1]


def forward(x: np.ndarray, layers: list[dict[str, np.ndarray]], act,
            residual: list[dict[str, np.ndarray]] = ()) -> np.ndarray:
    """The network's raw output for inputs ``x`` (n, in): the one numpy forward pass, which
    the runtime's policy and the trainers' host acting both run. ``layers``: dicts of ``w``
    (in, out) and ``b``, a hidden layer optionally with a LayerNorm (``ln_scale``,
    ``ln_bias``); ``act`` is applied after each hidden layer. With ``residual`` (SimBa's
    blocks, :func:`residual_stream`), ``layers`` are the first and the last layer."""
    if residual:
        first, last = layers
        h = residual_stream(x @ first["w"] + first["b"], residual, act)
        return h @ last["w"] + last["b"]
    for layer in layers[:-1]:
        h = x @ layer["w"] + layer["b"]
        if "ln_scale" in layer:
            h = layer_norm(h, layer["ln_scale"], layer["ln_bias"])
        x = act(h)
    return x @ layers[-1]["w"] + layers[-1]["b"]


def conv_features(pixels: np.ndarray, conv, strides) -> np.ndarray:
    """Pixels (n, H, W, C), values 0-255 -> features (n, embedding) through ``conv``, a list
    of (HWIO weights, bias): 'valid' convs with ``strides``, ReLU after each, pixels scaled by
    1/255; im2col and one matmul a layer (also the trainer's numpy host encoder)."""
    x = np.asarray(pixels, np.float32) * np.float32(1.0 / 255.0)
    for (w, b), s in zip(conv, strides):
        k = w.shape[0]
        win = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(1, 2))[:, ::s, ::s]
        cols = np.ascontiguousarray(win.transpose(0, 1, 2, 4, 5, 3))  # (n, h, w, k, k, c)
        n, h, ww = cols.shape[:3]
        x = np.maximum(cols.reshape(n * h * ww, -1) @ w.reshape(-1, w.shape[-1]) + b, 0.0)
        x = x.reshape(n, h, ww, -1)
    return x.reshape(len(x), -1)


def softmax(logits: np.ndarray) -> np.ndarray:
    """Probabilities of a categorical policy's logits (n, n_actions), row by row."""
    z = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return z / z.sum(axis=-1, keepdims=True)


def categorical_index(logits: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """One action index per row of ``logits`` (n, n_actions), drawn from softmax(logits) by
    inverting its CDF at u = Phi(noise), ``noise`` (n, 1) standard normal: the draw host
    acting makes from the same normal noise as the continuous policies (so a remote sampler
    needs no second kind of random numbers). Returns (n, 1) float32 indices."""
    cdf = np.cumsum(softmax(np.asarray(logits, np.float64)), axis=-1)
    u = 0.5 * (1.0 + erf(np.asarray(noise, np.float64) * (1.0 / math.sqrt(2.0))))
    index = np.minimum((cdf < u).sum(axis=-1, keepdims=True), logits.shape[-1] - 1)
    return index.astype(np.float32)


class NumpyPolicy:
    """``policy(obs) -> action`` for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``.
    A categorical policy (header ``n_actions``, version 4) returns the most probable action's
    index (an int64; (n,) for a batch), and :meth:`probabilities` the distribution to sample
    from."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], meta: dict,
                 conv: list[tuple[np.ndarray, np.ndarray]] | None = None,
                 residual: list[dict[str, np.ndarray]] | None = None):
        self.layers = [(np.ascontiguousarray(w, np.float32), np.ascontiguousarray(b, np.float32))
                       for w, b in layers]
        self.conv = [(np.ascontiguousarray(w, np.float32), np.ascontiguousarray(b, np.float32))
                     for w, b in (conv or [])]
        self.residual = [{k: np.ascontiguousarray(v, np.float32) for k, v in layer.items()}
                         for layer in (residual or [])]
        if self.residual and len(self.layers) != 2:
            raise ValueError(f"a residual policy has a first and a last layer; got"
                             f" {len(self.layers)} layers")
        self.strides = [int(s) for s in meta.get("conv_strides", [])]
        self.obs_shape = tuple(meta.get("obs_shape", [meta["obs_dim"]]))
        if len(self.strides) != len(self.conv):
            raise ValueError(f"{len(self.conv)} conv layers but {len(self.strides)} strides")
        self._layer_dicts = [{"w": w, "b": b} for w, b in self.layers]
        self.meta = meta
        self.act = ACTIVATIONS[meta["activation"]]
        low = np.asarray(meta["act_low"], np.float32)
        high = np.asarray(meta["act_high"], np.float32)
        self.center, self.half = (high + low) / 2, (high - low) / 2
        self.obs_dim, self.act_dim = int(meta["obs_dim"]), len(low)
        self.n_actions = int(meta.get("n_actions", 0))
        if not self.conv and self.layers[0][0].shape[0] != self.obs_dim:
            raise ValueError(f"the first layer takes {self.layers[0][0].shape[0]} inputs; the"
                             f" header says obs_dim {self.obs_dim}")

    @classmethod
    def load(cls, path: str | Path) -> "NumpyPolicy":
        """The policy in ``path`` (written by ``dsact export --format npz``); a file that is
        not one -- missing, truncated, another format -- raises :class:`PolicyFileError`."""
        path = Path(path)
        if not path.is_file():
            raise PolicyFileError(f"{path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as data:
                if "meta_json" not in data:
                    raise PolicyFileError(f"{path}: not a dsact npz policy (no meta_json)")
                meta = json.loads(bytes(data["meta_json"]).decode())
                if meta.get("format") != FORMAT or meta.get("version") not in READS:
                    raise PolicyFileError(f"{path}: format {meta.get('format')!r} version"
                                          f" {meta.get('version')!r}; this runtime reads {FORMAT}"
                                          f" {', '.join(map(str, READS))}")
                layers = [(data[f"layer_{i}_w"], data[f"layer_{i}_b"])
                          for i in range(meta["n_layers"])]
                conv = [(data[f"conv_{i}_w"], data[f"conv_{i}_b"])
                        for i in range(meta.get("n_conv", 0))]
                names = ("ln_scale", "ln_bias", "w1", "b1", "w2", "b2")
                residual = [{k: data[f"residual_{i}_{k}"] for k in names
                             if f"residual_{i}_{k}" in data}
                            for i in range(meta.get("n_residual", 0))]
            return cls(layers, meta, conv, residual)
        except PolicyFileError:
            raise
        except Exception as exc:  # zipfile, zlib, json and numpy raise many kinds for bad bytes
            raise PolicyFileError(f"{path}: not a readable dsact npz policy ({_what_it_is(path)};"
                                  f" {type(exc).__name__}); export one with `dsact export"
                                  " POLICY --format npz`") from None

    def encode(self, x: np.ndarray) -> np.ndarray:
        """Pixels (n, H, W, C) -> conv features (n, embedding)."""
        return conv_features(x, self.conv, self.strides)

    def __call__(self, obs) -> np.ndarray:
        out, single = self._outputs(obs)
        if self.n_actions:
            index = np.argmax(out[:, :self.n_actions], axis=-1).astype(np.int64)
            return index[0] if single else index
        # out is finite (checked), so the squashed action is too
        a = self.center + self.half * np.tanh(out[:, :self.act_dim])
        return a[0] if single else a

    def probabilities(self, obs) -> np.ndarray:
        """A categorical policy's action probabilities, (n_actions,) or (n, n_actions)."""
        if not self.n_actions:
            raise ValueError("probabilities are a categorical policy's; this policy is"
                             " continuous (its action is deterministic)")
        out, single = self._outputs(obs)
        p = softmax(out[:, :self.n_actions].astype(np.float64)).astype(np.float32)
        return p[0] if single else p

    def _outputs(self, obs) -> tuple[np.ndarray, bool]:
        """The network's output on checked observations, as a batch, and whether ``obs`` was
        one observation."""
        x = np.asarray(obs, np.float32)
        rank = len(self.obs_shape)
        single = x.ndim == rank
        if x.shape[x.ndim - rank:] != self.obs_shape or x.ndim not in (rank, rank + 1):
            want = ", ".join(map(str, self.obs_shape))
            raise ObservationError(f"observation has shape {x.shape}; this policy expects"
                                   f" ({want}{',' if rank == 1 else ''}) or (n, {want})")
        check_finite(x)
        if single:
            x = x[None]
        if self.conv:
            x = self.encode(x)
        out = forward(x, self._layer_dicts, self.act, self.residual)
        check_action(out)
        return out, single


def check_finite(obs: np.ndarray) -> None:
    """Refuse an observation holding NaN, inf or values beyond :data:`OBS_LIMIT` (shared
    with the JAX policy's check): an action computed from it would be NaN or arbitrary."""
    if not np.isfinite(obs).all():
        raise ObservationError(non_finite_message(obs))
    big = np.abs(np.asarray(obs, np.float64).reshape(-1)) > OBS_LIMIT
    if big.any():
        i = int(np.argmax(np.abs(np.asarray(obs, np.float64).reshape(-1))))
        raise ObservationError(
            f"observation has {int(big.sum())} value(s) beyond +-{OBS_LIMIT:g} (largest"
            f" {float(np.asarray(obs).reshape(-1)[i]):.3g} at flat index {i}); a policy acts on"
            " observations of the size it was trained on: check the sensor or its scaling")


def check_action(action: np.ndarray) -> None:
    """Refuse to return an action that is not finite (the network overflowed)."""
    if not np.isfinite(action).all():
        raise ObservationError("the policy's network overflowed on this observation (the"
                               " action is not finite); the observation is far from those it"
                               " was trained on, or its parameters are damaged")


def non_finite_message(obs: np.ndarray) -> str:
    """What is wrong with an observation holding NaN or infinite values (shared with the JAX
    policy's check): a deployed policy refuses them rather than act on them."""
    bad = np.flatnonzero(~np.isfinite(np.asarray(obs, np.float64).reshape(-1)))
    shown = ", ".join(str(int(i)) for i in bad[:5]) + (", ..." if len(bad) > 5 else "")
    return (f"observation has {len(bad)} non-finite value(s) (NaN or inf; flat index {shown});"
            " a policy acts on finite observations only: check the sensor or its driver")


def _what_it_is(path: Path) -> str:
    """A guess at what a file that is not an npz policy is, from its first bytes."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        return f"cannot read it: {exc.strerror}"
    if head.startswith(b"PK"):
        return "a damaged or truncated zip archive"
    if head[:1] == b"\x08":
        return "it looks like an ONNX model: run it with onnxruntime"
    if head.startswith(b"DSACT") or head[:1] in (b"\x82", b"\x83", b"\x84", b"\x85"):
        return "it looks like a dsact msgpack file: give it as the policy itself"
    return "not an npz archive"
