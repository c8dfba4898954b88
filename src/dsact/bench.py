"""Learner benchmark: how close one jitted update comes to the machine's matmul peak.

Prints ``iterations_per_s`` (averaged over whole policy-delay cycles), ``updates_per_s``
(iterations that include the actor/alpha/target update), ``matmul_gflops`` (fp32 matmul
peak measured in the same run), ``flops_per_iteration`` (dense-layer FLOPs of one iteration,
counted from the layer shapes, see :func:`flops_per_iteration`) and
``roofline_fraction = iterations_per_s * flops_per_iteration / (matmul_gflops * 1e9)``.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import registry
from .runs.outputs import to_json
from .algos import Batch
from .algos.base import observation_shape
from .config import AlgoConfig, ConfigError, build_config
from .networks import conv_output_shape, embedding_size


def _mlp_fwd(batch: int, sizes: list[int]) -> int:
    return sum(2 * batch * a * b for a, b in zip(sizes[:-1], sizes[1:]))


def _conv_fwd(batch: int, obs_shape, channels, kernels, strides) -> tuple[int, int]:
    """(all layers, first layer) forward FLOPs of the conv encoder on ``batch`` images."""
    total, first, c_in = 0, 0, obs_shape[-1]
    for i in range(len(kernels)):
        h, w, c = conv_output_shape(obs_shape, channels[: i + 1], kernels[: i + 1],
                                    strides[: i + 1])
        f = 2 * batch * h * w * c * kernels[i] ** 2 * c_in
        total, first, c_in = total + f, (f if i == 0 else first), c
    return total, first


def flops_per_iteration(cfg: AlgoConfig, obs_dim, act_dim: int, batch: int,
                        algo: str = "dsac-t") -> dict:
    """Dense and conv-layer FLOPs (2 per multiply-add) of one off-policy iteration, from
    layer shapes. ``obs_dim``: a flat size, or an image shape (H, W, C) for the conv encoder.

    Critic step: (target) policy forward on s'; n target critics and n critics forward;
    critics' backward (weight gradients for every layer, input gradients for every layer but
    the first, whose input is data). Actor step (every ``policy_delay`` iterations): policy
    forward; m critics forward on (s, pi(s)) (m = n, TD3/DDPG: 1); their input gradients down
    to the action (weight gradients are not needed); the policy's weight and input gradients
    (not the first layer's input). Elementwise work, Adam and Polyak updates are not counted.
    DSAC critics have two outputs (mean, sigma), SAC/TD3 critics one; RAC-SAC's networks take
    beta as one more input.

    Images: every network forward adds its encoder's forward; a backward that trains an
    encoder adds the encoder's weight gradients and its input gradients (but the first
    layer's), and the MLP's first layer then needs input gradients too. The critics'
    gradient trains their encoders; the actor's trains its own (``encoder`` separate) or
    none (shared: critic 1's encoder, stop-gradient).
    """
    image = np.ndim(obs_dim) != 0
    conv_f = conv_first = 0
    if image:
        encoder = tuple(cfg.conv_channels), tuple(cfg.conv_kernels), tuple(cfg.conv_strides)
        conv_f, conv_first = _conv_fwd(batch, tuple(obs_dim), *encoder)
        obs_dim = embedding_size(tuple(obs_dim), *encoder)
    conv_b = 2 * conv_f - conv_first  # weight gradients + input gradients but the first layer's
    family = registry.get(algo).family
    hidden = list(cfg.hidden_sizes)
    extra = 0
    if family == "dsac":
        n, critic_out, actor_out, m = (2 if cfg.twin_critics else 1), 2, 2 * act_dim, None
    elif family == "sac":
        n = cfg.ensemble_size or (2 if cfg.twin_critics else 1)
        critic_out, actor_out, m, extra = 1, 2 * act_dim, None, (1 if cfg.ensemble_size else 0)
    elif family == "td3":
        n, critic_out, actor_out, m = (2 if cfg.twin_critics else 1), 1, act_dim, 1
    else:
        raise ConfigError(f"the learner benchmark times off-policy updates; {algo!r} is on-policy")
    m = n if m is None else m
    critic = [obs_dim + extra + act_dim, *(getattr(cfg, "critic_hidden_sizes", ()) or hidden),
              critic_out]
    actor = [obs_dim + extra, *hidden, actor_out]
    c_f, a_f = _mlp_fwd(batch, critic), _mlp_fwd(batch, actor)
    c_first, a_first = 2 * batch * critic[0] * critic[1], 2 * batch * actor[0] * actor[1]
    if image:  # encoders on every forward; gradients into the trained encoders
        trains_actor_encoder = cfg.encoder == "separate"
        critic_step = ((a_f + conv_f) + n * (c_f + conv_f) + n * (c_f + conv_f)
                       + n * (c_f + c_f + conv_b))
        actor_step = ((a_f + conv_f) + m * (c_f + conv_f) + m * c_f + a_f
                      + ((a_f + conv_b) if trains_actor_encoder else (a_f - a_first)))
    else:
        critic_step = a_f + n * c_f + n * c_f + n * c_f + n * (c_f - c_first)
        actor_step = a_f + m * c_f + m * c_f + a_f + (a_f - a_first)
    return {"critic_step": critic_step, "actor_step": actor_step,
            "per_iteration": critic_step + actor_step / cfg.policy_delay}


#: (m, k, n) of the products the matmul peak is taken over: large square ones, and the
#: 256-row shapes of a minibatch through wide layers (numpy's BLAS was fastest on one of
#: those on a 2-core Xeon, 210 GFLOP/s against JAX's 149-168 on 2048^3).
PEAK_SHAPES = ((2048, 2048, 2048), (1024, 1024, 1024), (256, 1024, 1024), (256, 2048, 2048))


def matmul_peak_gflops(seconds: float = 1.5, detail: bool = False):
    """The best fp32 matmul GFLOP/s this machine shows now (the roofline's ceiling): the
    maximum over :data:`PEAK_SHAPES`, each timed with JAX (jitted) and with numpy's BLAS,
    whoever is faster. ``detail``: also return ``{"jax mxkxn": gflops, ...}``."""
    per = seconds / (2 * len(PEAK_SHAPES))
    found: dict[str, float] = {}
    for m, k, n in PEAK_SHAPES:
        a = np.random.default_rng(0).standard_normal((m, k), np.float32)
        b = np.random.default_rng(1).standard_normal((k, n), np.float32)
        ja, jb = jnp.asarray(a), jnp.asarray(b)
        f = jax.jit(lambda x, y: x @ y)
        for name, run in (("jax", lambda: f(ja, jb).block_until_ready()), ("numpy", lambda: a @ b)):
            run()
            best, t_end = 0.0, time.perf_counter() + per
            while time.perf_counter() < t_end:
                t = time.perf_counter()
                run()
                best = max(best, 2 * m * k * n / (time.perf_counter() - t) / 1e9)
            found[f"{name} {m}x{k}x{n}"] = round(best, 1)
    peak = max(found.values())
    return (peak, found) if detail else peak


def _time_steps(learner, state, batch, cycle: int, seconds: float) -> tuple[float, object]:
    """Iterations per second over whole cycles of ``cycle`` steps, for about ``seconds``.
    The steps are called as the trainer calls them (state donated, phase from the host)."""
    done = 0

    def step(state):
        nonlocal done
        state, _ = learner.step(state, batch, donate=True, phase=done)
        done += 1
        return state

    for _ in range(2 * cycle):  # compile and warm up
        state = step(state)
    jax.block_until_ready(state)
    start, t0 = done, time.perf_counter()
    while True:
        for _ in range(cycle):
            state = step(state)
        if (done - start) % (8 * cycle) == 0:
            jax.block_until_ready(state)
            if time.perf_counter() - t0 >= seconds:
                break
    jax.block_until_ready(state)
    return (done - start) / (time.perf_counter() - t0), state


def bench_learner(obs_dim, act_dim: int, seconds: float = 10.0, algo: str = "dsac-t",
                  batch_size: int = 256, **overrides) -> dict:
    """Run the learner benchmark; returns the JSON-able result dictionary. ``obs_dim``: a
    flat size, or an image shape (H, W, C) (uint8 pixels through the conv encoder)."""
    shape = observation_shape(obs_dim)
    if act_dim < 1:
        raise ValueError("obs_dim (or the obs shape) and act_dim must be positive")
    if registry.get(algo).on_policy:
        raise ConfigError(f"the learner benchmark times off-policy updates; {algo!r} is on-policy")
    cfg = build_config(algo=algo, batch_size=batch_size, **overrides)
    acfg = cfg.algo
    rng = np.random.default_rng(0)
    image = len(shape) == 3
    obs_dim = shape if image else shape[0]

    def observations():
        if image:  # uint8 pixels, as the replay buffer holds them
            return jnp.asarray(rng.integers(0, 256, (batch_size, *shape), dtype=np.uint8))
        return jnp.asarray(rng.normal(size=(batch_size, *shape)), jnp.float32)

    batch = Batch(
        obs=observations(),
        action=jnp.asarray(rng.uniform(-1, 1, (batch_size, act_dim)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=batch_size), jnp.float32),
        next_obs=observations(),
        terminated=jnp.asarray(rng.uniform(size=batch_size) < 0.01, jnp.float32))
    low, high = -np.ones(act_dim), np.ones(act_dim)
    learner = registry.make_algorithm(algo, acfg, obs_dim, low, high)
    state = learner.init(jax.random.PRNGKey(0))
    ticks = cpu_ticks()
    its, _ = _time_steps(learner, state, batch, acfg.policy_delay, seconds * 0.6)
    full = registry.make_algorithm(algo, dataclasses.replace(acfg, policy_delay=1), obs_dim,
                                   low, high)
    ups, _ = _time_steps(full, full.init(jax.random.PRNGKey(0)), batch, 1, seconds * 0.25)
    peak, peaks = matmul_peak_gflops(seconds=max(1.0, seconds * 0.15), detail=True)
    stolen = steal_fraction(ticks, cpu_ticks())
    flops = flops_per_iteration(acfg, obs_dim, act_dim, batch_size, algo)
    return {
        "algo": algo, "obs_dim": int(np.prod(shape)), "obs_shape": list(shape),
        "act_dim": act_dim, "batch_size": batch_size,
        "iterations_per_s": round(its, 2), "updates_per_s": round(ups, 2),
        "matmul_gflops": round(peak, 1), "matmul_peaks": peaks,
        "flops_per_iteration": int(flops["per_iteration"]),
        "roofline_fraction": round(its * flops["per_iteration"] / (peak * 1e9), 3),
        "steal_fraction": stolen,
        "backend": jax.default_backend(), "jax": jax.__version__, "machine": platform.machine(),
    }


def machine() -> str:
    """The CPU model and the cores this process may use, for a figure's caption: e.g.
    ``"AMD EPYC 7B13, 2 cores"`` (``/proc/cpuinfo``; the platform's name elsewhere)."""
    model = None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model or platform.processor() or platform.machine()}, {cores} cores"


def cpu_ticks(path: str = "/proc/stat") -> tuple[int, int] | None:
    """(steal, all) CPU ticks of the whole machine since boot: the first line of /proc/stat
    is ``cpu user nice system idle iowait irq softirq steal ...`` (Linux; None elsewhere)."""
    try:
        with open(path) as f:
            ticks = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return (ticks[7], sum(ticks)) if len(ticks) == 8 else None


def steal_fraction(before, after) -> float | None:
    """The share of the machine's CPU time that its hypervisor took between two
    :func:`cpu_ticks` readings: a virtual machine's cores are not all its own, and a
    benchmark there measures less than its cores could do."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round((after[0] - before[0]) / (after[1] - before[1]), 4)


def _rate(fn, seconds: float) -> float:
    """Calls per second of ``fn()`` over about ``seconds`` (after two warm-up calls)."""
    fn(), fn()
    done, t0 = 0, time.perf_counter()
    while True:
        for _ in range(50):
            fn()
        done += 50
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return done / elapsed


def bench_actor(obs_dim: int, act_dim: int, seconds: float = 6.0, algo: str = "dsac-t",
                env_id: str | None = None) -> dict:
    """Single-observation action throughput of the sampling side: numpy obs in, numpy action
    out, through the jitted act function (key folded on the device) and through the numpy
    host policy the trainer uses by default (``host_acting``).

    ``roundtrip_per_s``: a jitted identity on the same obs, the floor any act function pays
    for one host -> device -> host trip; ``act_vs_roundtrip`` is their ratio. With
    ``env_id``, ``env_steps_per_s`` of that env under random actions, measured in the same
    run, and ``act_vs_env`` = actions/s over env steps/s (> 1: acting is not the bottleneck).
    """
    cfg = build_config(algo=algo).algo
    learner = registry.make_algorithm(algo, cfg, obs_dim, -np.ones(act_dim), np.ones(act_dim))
    params = learner.init(jax.random.PRNGKey(0)).actor
    stochastic, deterministic = learner.make_act_fn(False), learner.make_act_fn(True)
    key = jax.random.PRNGKey(1)
    obs = np.random.default_rng(0).normal(size=(1, obs_dim)).astype(np.float32)
    counter = [0]

    def act(fn):
        def call():
            counter[0] += 1
            return np.asarray(fn(params, obs, key, counter[0]))
        return call

    identity = jax.jit(lambda x: x)
    share = seconds / (5 if env_id else 4)
    host_params, host_rng = jax.device_get(params), np.random.default_rng(0)
    res = {"algo": algo, "obs_dim": obs_dim, "act_dim": act_dim,
           "actions_per_s": round(_rate(act(stochastic), share), 1),
           "deterministic_actions_per_s": round(_rate(act(deterministic), share), 1),
           "host_actions_per_s": round(_rate(
               lambda: learner.host_act(host_params, obs, host_rng), share), 1),
           "roundtrip_per_s": round(_rate(lambda: np.asarray(identity(obs)), share), 1)}
    res["act_vs_roundtrip"] = round(res["actions_per_s"] / res["roundtrip_per_s"], 3)
    res["host_vs_jitted"] = round(res["host_actions_per_s"] / res["actions_per_s"], 3)
    if env_id:
        import gymnasium as gym
        env = gym.make(env_id)
        env.reset(seed=0)
        space = env.action_space
        space.seed(0)

        def env_step():
            _, _, term, trunc, _ = env.step(space.sample())
            if term or trunc:
                env.reset()

        res["env_id"] = env_id
        res["env_steps_per_s"] = round(_rate(env_step, share), 1)
        res["act_vs_env"] = round(res["actions_per_s"] / res["env_steps_per_s"], 3)
        res["host_act_vs_env"] = round(res["host_actions_per_s"] / res["env_steps_per_s"], 3)
        env.close()
    res.update(backend=jax.default_backend(), jax=jax.__version__)
    return res


def format_result(res: dict, as_json: bool) -> str:
    if as_json:
        return to_json(res)
    if "actions_per_s" in res:
        line = (f"{res['algo']} actor, obs {res['obs_dim']} x act {res['act_dim']}:"
                f" {res['actions_per_s']} actions/s (deterministic"
                f" {res['deterministic_actions_per_s']}), host numpy"
                f" {res['host_actions_per_s']} (ratio {res['host_vs_jitted']}); bare host-device round trip"
                f" {res['roundtrip_per_s']}/s (ratio {res['act_vs_roundtrip']})")
        if "env_steps_per_s" in res:
            line += (f"; {res['env_id']} steps {res['env_steps_per_s']}/s"
                     f" (actions/env steps {res['act_vs_env']})")
        return line
    obs = "x".join(map(str, res["obs_shape"]))
    return (f"{res['algo']} learner, obs {obs} x act {res['act_dim']}, batch"
            f" {res['batch_size']}: {res['iterations_per_s']} iterations/s,"
            f" {res['updates_per_s']} full updates/s; {res['flops_per_iteration'] / 1e9:.3f}"
            f" GFLOP/iteration; matmul peak {res['matmul_gflops']} GFLOP/s;"
            f" roofline fraction {res['roofline_fraction']}"
            + (f"; CPU stolen by the hypervisor {res['steal_fraction']:.1%}"
               if res.get("steal_fraction") is not None else ""))
