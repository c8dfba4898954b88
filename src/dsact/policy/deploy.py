"""Per-action latency of the deployment runtimes, on one core (``dsact deploy bench``; the
real-time drive of ``dsact deploy run`` is :mod:`dsact.experiments.realtime`).

One observation in, one action out, as a controller calls it: the numpy runtime
(:mod:`dsact.policy.runtime`) and, when onnxruntime is installed, the ONNX export with one intra-op
thread. The process is pinned to one CPU for the measurement (``os.sched_setaffinity``), so
BLAS cannot spread a call over several cores.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .export import export_npz, export_onnx, load_any, player_info
from .runtime import NumpyPolicy


@contextmanager
def one_core():
    """This process pinned to one of its CPUs while a measurement runs (so BLAS cannot spread
    a call over several), its CPUs given back after."""
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cpus)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, cpus)


def numpy_runtime(policy) -> NumpyPolicy:
    """The numpy runtime of a loaded policy (:func:`load_any`'s): itself if it is one, else its
    npz export read back, as a robot would load it."""
    if isinstance(policy, NumpyPolicy):
        return policy
    with tempfile.TemporaryDirectory() as d:
        return NumpyPolicy.load(export_npz(policy, Path(d) / "policy.npz"))


def _latencies(fn, obs: np.ndarray, calls: int) -> np.ndarray:
    for i in range(200):  # warm-up
        fn(obs[i % len(obs)])
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn(obs[i % len(obs)])
        out[i] = time.perf_counter() - t
    return out * 1e3  # ms


def summary(prefix: str, ms: np.ndarray) -> dict:
    return {f"{prefix}_median_ms": round(float(np.median(ms)), 4),
            f"{prefix}_p99_ms": round(float(np.percentile(ms, 99)), 4),
            f"{prefix}_max_ms": round(float(np.max(ms)), 4)}


def _observations(shape: tuple[int, ...]) -> np.ndarray:
    """256 observations to time a policy on: pixels 0-255 for images, else standard normal."""
    rng = np.random.default_rng(0)
    if len(shape) == 3:  # pixels
        return rng.integers(0, 256, (256, *shape)).astype(np.float32)
    return rng.normal(size=(256, *shape)).astype(np.float32)


def _onnx_session(path: Path):
    """An onnxruntime session on one intra-op thread (as a controller runs it)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _bench_onnx_file(source: Path, calls: int) -> dict:
    """The latency of an exported ``.onnx`` file in onnxruntime alone (the numpy runtime
    reads ``.npz`` exports, not ONNX)."""
    from ..errors import ConfigError

    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        raise ConfigError(f"timing {source} needs onnxruntime: pip install 'dsact[export]'") from None
    try:
        session = _onnx_session(source)
    except Exception as exc:  # onnxruntime's own error types
        raise ConfigError(f"{source}: not an ONNX model onnxruntime can run"
                          f" ({str(exc).splitlines()[0][:200]})") from None
    shape = tuple(session.get_inputs()[0].shape[1:])
    if not all(isinstance(d, int) for d in shape):
        raise ConfigError(f"{source}: its input {session.get_inputs()[0].shape} has no fixed"
                          " observation shape to time it on")
    name = session.get_modelmeta().graph_name  # dsact's exports: dsact_<algo>_<env id>
    _, algo, env_id = name.split("_", 2) if name.count("_") >= 2 else ("", "?", name or "?")
    obs = _observations(shape)
    out = session.get_outputs()[0].shape
    with one_core():
        run = lambda o: session.run(None, {"obs": o[None]})[0]  # noqa: E731
        res = {"policy": str(source), "env_id": env_id, "algo": algo,
               "obs_dim": int(np.prod(shape)), "act_dim": out[1] if len(out) > 1 else 1,
               "calls": calls, "machine": platform.processor() or platform.machine(),
               "numpy": "an .onnx file: only onnxruntime is timed (export the policy as .npz"
                        " to time the numpy runtime)",
               **summary("onnx", _latencies(run, obs, calls))}
    res["budget_50hz_ms"] = 20.0
    return res


def bench_deploy(source: str | Path, calls: int = 10_000, which: str = "final") -> dict:
    """Latency of one action call of the policy in ``source`` (a run directory, a
    ``policy_*.msgpack`` or an exported ``.npz``) in the numpy runtime and, where
    onnxruntime is installed, in its ONNX export; an exported ``.onnx`` in onnxruntime
    alone. Milliseconds, on one pinned core."""
    if Path(source).suffix.lower() == ".onnx" and Path(source).is_file():
        return _bench_onnx_file(Path(source), calls)
    policy = load_any(source, which)
    info = player_info(policy)
    obs = _observations(tuple(info["obs_shape"]))
    with one_core():
        with tempfile.TemporaryDirectory() as d:
            runtime = numpy_runtime(policy)
            res = {"policy": str(source), "env_id": info["env_id"], "algo": info["algo"],
                   "obs_dim": int(np.prod(obs.shape[1:])), "act_dim": runtime.act_dim, "calls": calls,
                   "machine": platform.processor() or platform.machine()}
            res.update(summary("numpy", _latencies(runtime, obs, calls)))
            try:
                import onnxruntime as ort
            except ImportError:
                res["onnx"] = "onnxruntime is not installed (pip install 'dsact[export]')"
            else:
                del ort
                session = _onnx_session(export_onnx(policy, Path(d) / "policy.onnx"))
                run = lambda o: session.run(None, {"obs": o[None]})[0]  # noqa: E731
                res.update(summary("onnx", _latencies(run, obs, calls)))
    res["budget_50hz_ms"] = 20.0
    return res


def format_result(res: dict) -> str:
    line = (f"{res['algo']} on {res['env_id']} ({res['obs_dim']} -> {res['act_dim']}), one core,"
            f" {res['calls']} calls: ")
    line += (f"numpy runtime median {res['numpy_median_ms']} ms, p99 {res['numpy_p99_ms']} ms,"
             f" max {res['numpy_max_ms']} ms; " if "numpy_p99_ms" in res else
             f"numpy runtime: {res['numpy']}; ")
    if "onnx_p99_ms" in res:
        line += (f"onnxruntime median {res['onnx_median_ms']} ms, p99 {res['onnx_p99_ms']} ms,"
                 f" max {res['onnx_max_ms']} ms")
    else:
        line += f"ONNX: {res['onnx']}"
    if "residual_cycle_p99_ms" in res:
        line += (f"; the residual task's whole action (classical command + numpy correction)"
                 f" median {res['residual_cycle_median_ms']} ms, p99"
                 f" {res['residual_cycle_p99_ms']} ms, of which the classical controller"
                 f" median {res['classical_median_ms']} ms, p99 {res['classical_p99_ms']} ms")
    return line + " (50 Hz budget: 20 ms)"
