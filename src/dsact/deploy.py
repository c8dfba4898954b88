"""Per-action latency of the deployment runtimes, on one core (``dsact deploy bench``).

One observation in, one action out, as a controller calls it: the numpy runtime
(:mod:`dsact.runtime`) and, when onnxruntime is installed, the ONNX export with one intra-op
thread. The process is pinned to one CPU for the measurement (``os.sched_setaffinity``), so
BLAS cannot spread a call over several cores.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from .config import ConfigError
from .export import export_npz, export_onnx, load_source
from .runtime import NumpyPolicy


def _latencies(fn, obs: np.ndarray, calls: int) -> np.ndarray:
    for i in range(200):  # warm-up
        fn(obs[i % len(obs)])
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn(obs[i % len(obs)])
        out[i] = time.perf_counter() - t
    return out * 1e3  # ms


def _summary(prefix: str, ms: np.ndarray) -> dict:
    return {f"{prefix}_median_ms": round(float(np.median(ms)), 4),
            f"{prefix}_p99_ms": round(float(np.percentile(ms, 99)), 4),
            f"{prefix}_max_ms": round(float(np.max(ms)), 4)}


def bench_deploy(source: str | Path, calls: int = 10_000, which: str = "final") -> dict:
    policy = load_source(source, which)
    rng = np.random.default_rng(0)
    if len(policy.spec.obs_shape) == 3:  # pixels
        obs = rng.integers(0, 256, (256, *policy.spec.obs_shape)).astype(np.float32)
    else:
        obs = rng.normal(size=(256, policy.spec.obs_dim)).astype(np.float32)
    res = {"policy": str(source), "env_id": policy.spec.env_id, "algo": policy.config.run.algo,
           "obs_dim": policy.spec.obs_dim, "act_dim": policy.spec.act_dim, "calls": calls,
           "machine": platform.processor() or platform.machine()}
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        with tempfile.TemporaryDirectory() as d:
            runtime = NumpyPolicy.load(export_npz(policy, Path(d) / "policy.npz"))
            res.update(_summary("numpy", _latencies(runtime, obs, calls)))
            try:
                import onnxruntime as ort
            except ImportError:
                res["onnx"] = "onnxruntime is not installed (pip install 'dsact[export]')"
            else:
                options = ort.SessionOptions()
                options.intra_op_num_threads = options.inter_op_num_threads = 1
                session = ort.InferenceSession(str(export_onnx(policy, Path(d) / "policy.onnx")),
                                               options, providers=["CPUExecutionProvider"])
                run = lambda o: session.run(None, {"obs": o[None]})[0]  # noqa: E731
                res.update(_summary("onnx", _latencies(run, obs, calls)))
    finally:
        os.sched_setaffinity(0, cpus)
    res["budget_50hz_ms"] = 20.0
    return res


def format_result(res: dict) -> str:
    line = (f"{res['algo']} on {res['env_id']} ({res['obs_dim']} -> {res['act_dim']}), one core,"
            f" {res['calls']} calls: numpy runtime median {res['numpy_median_ms']} ms, p99"
            f" {res['numpy_p99_ms']} ms, max {res['numpy_max_ms']} ms")
    if "onnx_p99_ms" in res:
        line += (f"; onnxruntime median {res['onnx_median_ms']} ms, p99 {res['onnx_p99_ms']} ms,"
                 f" max {res['onnx_max_ms']} ms")
    else:
        line += f"; ONNX: {res['onnx']}"
    return line + " (50 Hz budget: 20 ms)"


def run_realtime(source: str | Path, hz: float = 50.0, seconds: float | None = None,
                 seed: int = 10_000, path: str = "straight", which: str = "final") -> dict:
    """Drive ``dsact/MobileRobot-v0`` in real time with the numpy runtime, as the robot's
    controller would: every 1/hz s read the observation, compute the action, step the plant
    (the simulator stands in for the robot), sleep to the next deadline. Reports the action
    latency, missed deadlines (a cycle's work ending after its deadline), the jitter of the
    cycle starts and the drive's outcome. ``seconds``: stop early (default: one episode)."""
    from .envs.robot import MobileRobotEnv

    src = Path(source)
    with tempfile.TemporaryDirectory() as d:
        runtime = (NumpyPolicy.load(src) if src.suffix == ".npz" else
                   NumpyPolicy.load(export_npz(load_source(src, which), Path(d) / "p.npz")))
    env = MobileRobotEnv(path=path)
    if runtime.obs_dim != env.observation_space.shape[0]:
        raise ConfigError(f"{source} takes {runtime.obs_dim} observations; dsact/MobileRobot-v0"
                          f" gives {env.observation_space.shape[0]}: is it a robot policy?")
    obs, _ = env.reset(seed=seed)
    period = 1.0 / hz
    latency, starts, missed, info, done = [], [], 0, {}, False
    deadline = time.perf_counter()
    while not done:
        start = time.perf_counter()
        starts.append(start)
        deadline += period
        action = runtime(obs)
        latency.append(time.perf_counter() - start)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc or (seconds is not None and env.t >= seconds - 1e-9)
        now = time.perf_counter()
        if now > deadline:
            missed += 1
            deadline = now  # start the next cycle at once, from here
        else:
            time.sleep(deadline - now)
    ms = np.asarray(latency) * 1e3
    intervals = np.diff(starts) * 1e3 if len(starts) > 1 else np.zeros(1)
    outcome = ("success" if info.get("success") else "collision" if info.get("collision") else
               "left the corridor" if info.get("left_corridor") else "stopped")
    return {"policy": str(source), "hz": hz, "cycles": len(latency), "missed_deadlines": missed,
            **_summary("action", ms), "period_ms": round(period * 1e3, 3),
            "jitter_ms": round(float(np.std(intervals)), 4),
            "max_period_ms": round(float(np.max(intervals)), 4), "outcome": outcome,
            "drive_s": round(env.t, 2)}
