"""Export a trained policy for deployment: the numpy runtime's npz (:mod:`dsact.policy.runtime`) or ONNX.

Both hold the deterministic policy only: the actor's layers (with any fixed extra input, such
as RAC-SAC's acting beta, folded into the first layer's bias; for SimBa's residual actor also
its blocks and final LayerNorm), the activation and the action bounds. ``dsact export
RUN_DIR_OR_POLICY --format npz|onnx`` and ``dsact deploy bench`` use these functions.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from ..runs.outputs import writing, write_output
from ..config import ConfigError
from .jax_policy import Policy
from .runtime import FORMAT, LAYER_NORM_EPS, OBS_LIMIT, NumpyPolicy

ONNX_OPSET = 17  # Erf (13): the exact GELU; LayerNormalization (17); onnxruntime 1.17+ runs it


def policy_file(path: str | Path, which: str = "final") -> Path:
    """The file a policy argument names: a run directory's ``policy_<which>.msgpack``, or
    the file itself."""
    path = Path(path)
    return path / f"policy_{which}.msgpack" if path.is_dir() else path


#: What :func:`load_any` takes, in the words of its refusals.
POLICY_SOURCES = ("a run directory, a policy_*.msgpack, a checkpoint (checkpoints/ckpt_*.msgpack)"
                  " or an exported .npz")


def load_any(path: str | Path, which: str = "final") -> Policy | NumpyPolicy:
    """The one entry that opens a policy, for every command and the API: a run directory (its
    ``policy_<which>.msgpack``), a policy file or a run's checkpoint (a :class:`Policy`), or
    an exported ``.npz`` (a :class:`~dsact.policy.runtime.NumpyPolicy`); both are
    ``policy(obs) -> action``. A path that does not exist, a folder that is not a run, or a
    run without that policy file is refused in one line (a :class:`ConfigError`)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path} does not exist; give {POLICY_SOURCES}")
    if path.is_dir() and not (path / "config.json").is_file():
        raise ConfigError(f"{path} is not a run directory (it has no config.json)")
    if path.suffix.lower() == ".npz" and not path.is_dir():
        return NumpyPolicy.load(path)
    file = policy_file(path, which)
    if not file.is_file():
        from ..runs.checkpoint import list_checkpoints

        run = file.parent
        kept = list_checkpoints(run)
        instead = (f"give its newest checkpoint ({kept[-1]}), or finish the run with"
                   f" `dsact train --resume {run}`" if kept else f"give {POLICY_SOURCES}")
        raise ConfigError(f"{file} does not exist: the run has not written its policy_{which}"
                          f" (stopped before its end?); {instead}")
    return Policy.load(file)


def player_info(policy: Policy | NumpyPolicy) -> dict:
    """``{"env_id", "algo", "obs_shape", "env_settings", "env_wrappers"}`` of either kind of
    loaded policy (:func:`load_any`): what a command needs to play it on its env."""
    if isinstance(policy, NumpyPolicy):
        m = policy.meta
        return {"env_id": m["env_id"], "algo": m.get("algo", "?"), "obs_shape": policy.obs_shape,
                "env_settings": m.get("env_settings", {}), "env_wrappers": m.get("env_wrappers", [])}
    rc = policy.config.run
    return {"env_id": policy.spec.env_id, "algo": rc.algo, "obs_shape": tuple(policy.spec.obs_shape),
            "env_settings": {k: getattr(rc, k) for k in ENV_SETTINGS},
            "env_wrappers": list(policy.spec.wrappers)}


def player_env_config(info: dict, source):
    """The run settings (:class:`~dsact.config.RunConfig`) that rebuild the env a loaded
    policy acts in from its :func:`player_info` (its id, action repeat, frame stack, ...;
    gymnasium's env, whichever backend trained it). A policy trained on an env instance
    with wrappers is refused: the id alone does not rebuild them, nor their state."""
    import dataclasses

    from ..config import RunConfig

    if info["env_wrappers"]:
        raise ConfigError(
            f"{source} was trained on an env instance with {', '.join(info['env_wrappers'])},"
            f" which cannot be rebuilt from the id {info['env_id']} (a wrapper's state, such as"
            " observation statistics, is not saved): evaluate it in Python on the same wrapped"
            " env (dsact.evaluate_policy(policy, env))")
    settings = {k: v for k, v in info["env_settings"].items() if k != "env_backend"}
    return dataclasses.replace(RunConfig(), env_id=info["env_id"], env_backend="gymnasium",
                               **settings)


#: The run settings that shape the env a policy acts in (dsact.envs.make_run_env), carried
#: into exported files so that ``dsact eval`` plays an npz on the env it was trained on.
ENV_SETTINGS = ("env_backend", "action_repeat", "end_without_reward", "frame_stack", "grayscale")


Pair = tuple[np.ndarray, np.ndarray]


def deployable(policy: Policy | NumpyPolicy
               ) -> tuple[list[Pair], dict, list[Pair], list[dict[str, np.ndarray]]]:
    """``(layers, meta, conv, residual)`` of the deterministic policy, extra inputs folded in;
    ``conv``: the encoder's (HWIO weights, bias) of an image policy, else empty; ``residual``:
    a residual actor's blocks and final LayerNorm (:func:`dsact.networks.init_residual`'s
    middle layers, between ``layers``' two), else empty. An exported npz gives back what it
    holds (so it can be exported to ONNX too)."""
    from .runtime import is_residual

    if isinstance(policy, NumpyPolicy):
        return (list(policy.layers), dict(policy.meta), list(policy.conv),
                list(policy.residual))
    spec = policy.spec
    actor = jax.device_get(policy.actor)
    conv: list[Pair] = []
    if isinstance(actor, dict):  # image policy: {"conv", "mlp"}
        conv = [(np.asarray(l["w"], np.float32), np.asarray(l["b"], np.float32))
                for l in actor["conv"]]
        actor = actor["mlp"]
    residual: list[dict[str, np.ndarray]] = []
    if is_residual(actor):
        residual = [{k: np.asarray(v, np.float32) for k, v in layer.items()}
                    for layer in actor[1:-1]]
        actor = [actor[0], actor[-1]]
    layers = [(np.asarray(l["w"], np.float32), np.asarray(l["b"], np.float32)) for l in actor]
    extra = np.asarray(policy.algo.extra_policy_inputs(), np.float32)
    if extra.size:  # x_ext @ W + b = obs @ W[:d] + (extra @ W[d:] + b)
        w, b = layers[0]
        d = layers[0][0].shape[0] - extra.size
        layers[0] = (w[:d], (b + extra @ w[d:]).astype(np.float32))
    cfg = policy.config
    meta = {"env_id": spec.env_id, "algo": cfg.run.algo, "activation": cfg.algo.activation,
            "obs_dim": spec.obs_dim, "act_low": list(spec.act_low), "act_high": list(spec.act_high),
            "iteration": policy.meta.get("iteration"), "env_steps": policy.meta.get("env_steps"),
            "env_settings": {k: getattr(cfg.run, k) for k in ENV_SETTINGS},
            "env_wrappers": list(spec.wrappers),
            **({"n_actions": spec.n_actions} if spec.discrete else {})}
    if conv:
        meta.update(obs_shape=list(spec.obs_shape),
                    conv_strides=[int(x) for x in policy.algo.conv_strides])
    return layers, meta, conv, residual


def export_npz(policy: Policy | NumpyPolicy, path: str | Path) -> Path:
    """Write the numpy runtime's file, atomically (plain arrays and a JSON header; no pickle)."""
    layers, meta, conv, residual = deployable(policy)
    # the oldest format that holds it
    version = 4 if meta.get("n_actions") else 3 if residual else 2 if conv else 1
    meta = {**meta, "format": FORMAT, "version": version, "n_layers": len(layers),
            **({"n_conv": len(conv)} if conv else {}),
            **({"n_residual": len(residual)} if residual else {})}
    arrays = {"meta_json": np.frombuffer(json.dumps(meta).encode(), np.uint8)}
    for i, (w, b) in enumerate(layers):
        arrays[f"layer_{i}_w"], arrays[f"layer_{i}_b"] = w, b
    for i, (w, b) in enumerate(conv):
        arrays[f"conv_{i}_w"], arrays[f"conv_{i}_b"] = w, b
    for i, layer in enumerate(residual):
        for k, v in layer.items():
            arrays[f"residual_{i}_{k}"] = v
    path = Path(path)
    with writing(path) as f:
        np.savez(f, **arrays)
    NumpyPolicy.load(path)  # refuse to leave a file the runtime cannot read
    return path


class _OnnxGraph:
    """The nodes and constants of one ONNX graph, built layer by layer (the numpy runtime's
    forward pass, node for node)."""

    def __init__(self, helper, numpy_helper, activation: str):
        self.helper, self.numpy_helper, self.activation = helper, numpy_helper, activation
        self.inits, self.nodes = [], []

    def const(self, name, value):
        self.inits.append(self.numpy_helper.from_array(np.asarray(value), name))
        return name

    def node(self, op, inputs, name, **attrs):
        self.nodes.append(self.helper.make_node(op, inputs, [name], name=name, **attrs))
        return name

    def pixels(self, x, conv, strides):
        """NHWC pixels -> NCHW for ONNX's Conv, scaled; back to NHWC before flattening."""
        x = self.node("Mul", [self.node("Transpose", [x], "to_nchw", perm=[0, 3, 1, 2]),
                              self.const("pixel_scale", np.float32(1.0 / 255.0))], "pixels")
        for i, ((w, b), s) in enumerate(zip(conv, strides)):
            x = self.node("Relu", [self.node(
                "Conv", [x, self.const(f"conv_w{i}", w.transpose(3, 2, 0, 1).copy()),
                         self.const(f"conv_b{i}", b)], f"conv{i}", strides=[s, s])],
                f"conv_relu{i}")
        return self.node("Flatten", [self.node("Transpose", [x], "to_nhwc", perm=[0, 2, 3, 1])],
                         "features", axis=1)

    def linear(self, x, w, b, tag):
        return self.node("Add", [self.node("MatMul", [x, self.const(f"w{tag}", w)], f"matmul{tag}"),
                                 self.const(f"b{tag}", b)], f"linear{tag}")

    def activate(self, x, tag):
        if self.activation == "gelu":  # 0.5 x (1 + erf(x / sqrt 2)), the exact GELU
            e = self.node("Erf", [self.node("Mul", [x, self.const(
                f"inv_sqrt2_{tag}", np.float32(1 / np.sqrt(2)))], f"scaled{tag}")], f"erf{tag}")
            one_plus = self.node("Add", [e, self.const(f"one{tag}", np.float32(1.0))],
                                 f"one_plus{tag}")
            half_x = self.node("Mul", [x, self.const(f"half{tag}", np.float32(0.5))], f"halfx{tag}")
            return self.node("Mul", [half_x, one_plus], f"gelu{tag}")
        if self.activation in ("relu", "tanh"):
            return self.node(self.activation.capitalize(), [x], f"{self.activation}{tag}")
        if self.activation == "elu":
            return self.node("Elu", [x], f"elu{tag}", alpha=1.0)
        raise ConfigError(f"no ONNX export for activation {self.activation!r}")

    def layer_norm(self, x, layer, tag):
        return self.node("LayerNormalization", [x, self.const(f"ln_scale{tag}", layer["ln_scale"]),
                                                self.const(f"ln_bias{tag}", layer["ln_bias"])],
                         f"layer_norm{tag}", axis=-1, epsilon=LAYER_NORM_EPS)

    def trunk(self, x, layers, residual):
        """The policy network: an MLP, or SimBa's h + W2 act(W1 LN(h) + b1) + b2 per block and
        a final LayerNorm."""
        if not residual:
            for i, (w, b) in enumerate(layers):
                x = self.linear(x, w, b, i)
                if i < len(layers) - 1:
                    x = self.activate(x, i)
            return x
        x = self.linear(x, *layers[0], "0")
        for i, block in enumerate(residual[:-1]):
            inner = self.activate(self.linear(self.layer_norm(x, block, f"_block{i}"), block["w1"],
                                              block["b1"], f"_block{i}_1"), f"_block{i}")
            x = self.node("Add", [x, self.linear(inner, block["w2"], block["b2"], f"_block{i}_2")],
                          f"residual{i}")
        return self.linear(self.layer_norm(x, residual[-1], "_final"), *layers[1], "1")

    def squash(self, x, act_dim, low, high):
        """The mean's half of the head, squashed into the action bounds: the output ``action``."""
        mean = self.node("Slice", [x, self.const("starts", np.array([0], np.int64)),
                                   self.const("ends", np.array([act_dim], np.int64)),
                                   self.const("axes", np.array([1], np.int64))], "mean")
        squashed = self.node("Mul", [self.node("Tanh", [mean], "tanh_mean"),
                                     self.const("half_range", (high - low) / 2)], "scaled_action")
        self.nodes.append(self.helper.make_node(
            "Add", [squashed, self.const("center", (high + low) / 2)], ["action"], name="action"))

    def categorical(self, logits):
        """A categorical policy's head: ``action``, the most probable action's index (n,)
        int64, and ``probabilities`` (n, n_actions), softmax(logits), to sample from."""
        self.nodes.append(self.helper.make_node("ArgMax", [logits], ["action"], name="action",
                                                axis=1, keepdims=0))
        self.nodes.append(self.helper.make_node("Softmax", [logits], ["probabilities"],
                                                name="probabilities", axis=1))


def export_onnx(policy: Policy | NumpyPolicy, path: str | Path) -> Path:
    """Write an ONNX model: input ``obs`` (n, obs_dim) float32 -- image policies: (n, H, W, C)
    pixels 0-255 as float32 -- output ``action`` (n, act_dim); a categorical policy's
    ``action`` is the most probable index (n,) int64, with ``probabilities`` (n, n_actions)
    beside it. Observations beyond
    :data:`~dsact.policy.runtime.OBS_LIMIT` are clipped to it (the runtimes refuse them); one
    holding NaN makes the runtime fail (at the node ``observation_has_nan_refused``) rather
    than return a NaN action."""
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise ConfigError("ONNX export needs the onnx package: pip install 'dsact[export]'") from None
    layers, meta, conv, residual = deployable(policy)
    act_dim = len(meta["act_low"])
    low, high = np.asarray(meta["act_low"], np.float32), np.asarray(meta["act_high"], np.float32)
    g = _OnnxGraph(helper, numpy_helper, meta["activation"])
    rank = 1 + len(meta.get("obs_shape", [meta["obs_dim"]]))
    # A graph has no "raise": an observation holding NaN gets a shape no tensor can take
    # (every dimension -1), so the runtime fails on the node named for it instead of
    # returning a NaN action; values beyond the runtimes' limit are clipped to it.
    nan = g.node("ReduceMax", [g.node("Cast", [g.node("IsNaN", ["obs"], "obs_isnan")],
                                      "obs_nan_flags", to=TensorProto.FLOAT)],
                 "obs_nan_max", keepdims=0)
    shape = g.node("Where", [g.node("Greater", [nan, g.const("zero", np.float32(0.0))],
                                    "obs_has_nan"),
                             g.const("no_shape", np.full(rank, -1, np.int64)),
                             g.node("Shape", ["obs"], "obs_shape")], "obs_shape_or_none")
    x = g.node("Reshape", ["obs", shape], "observation_has_nan_refused")
    x = g.node("Clip", [x, g.const("obs_min", np.float32(-OBS_LIMIT)),
                        g.const("obs_max", np.float32(OBS_LIMIT))], "obs_clipped")
    if conv:
        x = g.pixels(x, conv, meta["conv_strides"])
    out = g.trunk(x, layers, residual)
    n_actions = meta.get("n_actions", 0)
    if n_actions:
        g.categorical(out)
        outputs = [helper.make_tensor_value_info("action", TensorProto.INT64, ["n"]),
                   helper.make_tensor_value_info("probabilities", TensorProto.FLOAT,
                                                 ["n", n_actions])]
    else:
        g.squash(out, act_dim, low, high)
        outputs = [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["n", act_dim])]
    graph = helper.make_graph(
        g.nodes, f"dsact_{meta['algo']}_{meta['env_id']}",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT,
                                       ["n", *meta.get("obs_shape", [meta["obs_dim"]])])],
        outputs, g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="dsact")
    model.ir_version = 8  # readable by onnxruntime 1.17 and later
    onnx.checker.check_model(model)
    path = Path(path)
    write_output(path, model.SerializeToString())
    return path
