import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one worker per core (pytest-xdist): each takes one XLA thread, as two
    # pinned runs do, instead of every worker spreading its matmuls over every core
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false"
                                       " intra_op_parallelism_threads=1")

from dsact import compile_cache

# every test's compiled programs go to the machine's dsact cache, as a user's runs do (results
# are unchanged: tests/test_compile_cache.py): the many tests that build the same small update
# load it instead of compiling it again, within one session and across sessions
compile_cache.enable()

import csv
import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def with_eq8(algo_cfg, settings):
    """``algo_cfg`` with the paper's critic loss, eq. (8), unless ``settings`` name one (the
    paper protocol's default is the authors' ``official-2025``)."""
    if "critic_loss" in settings:
        return algo_cfg
    return dataclasses.replace(algo_cfg, critic_loss="paper")


def benchmark_script(name: str):
    """benchmarks/<name>.py as a module (the scripts are not a package), and its path."""
    import importlib.util

    path = BENCHMARKS / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, path


def assert_policy_round_trips(model, obs, want, tmp_path) -> None:
    """``model`` (a trained DSACT) acts ``want`` on ``obs`` (to 1e-5) as itself, after
    save/load with an identical state, as a saved policy file, as the exported npz in the numpy
    runtime and as ONNX in onnxruntime (if installed)."""
    import jax

    from dsact import DSACT, load_policy

    np.testing.assert_allclose(model.predict(obs)[0], want, atol=1e-5)
    loaded = DSACT.load(model.save(tmp_path / "m.dsact"))
    for a, b in zip(jax.tree_util.tree_leaves(loaded._state),
                    jax.tree_util.tree_leaves(model._current_state())):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(loaded.predict(obs)[0], want, atol=1e-5)
    loaded.close()
    model.policy.save(tmp_path / "policy.msgpack")
    policy, _ = load_policy(tmp_path / "policy.msgpack")
    np.testing.assert_allclose(policy(obs), want, atol=1e-5)
    assert_exports_act_alike(policy, obs, want, tmp_path)


def assert_exports_act_alike(policy, obs, want, tmp_path) -> None:
    """``policy``'s npz export in the numpy runtime and its ONNX export in onnxruntime (if
    installed) act ``want`` on ``obs``, to 1e-5."""
    from dsact.policy.export import export_npz, export_onnx
    from dsact.policy.runtime import NumpyPolicy

    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    np.testing.assert_allclose(runtime(obs), want, atol=1e-5, rtol=0)
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")),
                                   providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(None, {"obs": obs})[0], want, atol=1e-5, rtol=0)


def refused(capsys, argv, *needles) -> str:
    """``dsact ARGV`` exits 2 with one error line holding every needle; returns the line."""
    from dsact.cli import main

    capsys.readouterr()
    assert main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("dsact: error:"), lines
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def file_tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes: a folder left intact compares equal."""
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def progress_rows(path) -> list[dict]:
    """progress.csv of a run directory (or the file itself) as dicts, without the timing
    columns (wall_s, eval_s): what two runs that should agree must write alike."""
    path = Path(path)
    with open(path / "progress.csv" if path.is_dir() else path) as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "eval_s")}
                for r in csv.DictReader(f)]


#: Tolerance for float32 results computed on another machine (a file in tests/data, a figure
#: in the docs): XLA picks kernels by CPU (AVX-512 on Intel, AVX2 on AMD), which may round
#: the last bit differently; seen: one element of 6e-8 (one ulp) on an AMD EPYC.
ULPS_ACROSS_CPUS = 8


def assert_equal_to_rounding(actual, expected, ulps: int = ULPS_ACROSS_CPUS) -> None:
    """``actual`` equals ``expected`` up to ``ulps`` units in the last place of float32 at
    the largest magnitude of ``expected``: the comparison for results computed on another
    CPU. Results computed in the same run are compared exactly."""
    expected = np.asarray(expected, np.float32)
    atol = ulps * np.finfo(np.float32).eps * max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(np.asarray(actual, np.float32), expected, rtol=0, atol=atol)


class PointEnv(gym.Env):
    """1-D point: x' = clip(x + 0.2 a), reward -x^2; 40 steps; start x ~ U(-1, 1).
    Learnable in a few thousand updates; a random policy scores far below a good one."""

    def __init__(self, terminate_at: int | None = None, low=-1.0, high=1.0):
        self.observation_space = gym.spaces.Box(-2, 2, (2,), np.float32)
        self.action_space = gym.spaces.Box(np.float32(low), np.float32(high), (1,), np.float32)
        self.terminate_at = terminate_at
        self.t = 0
        self.x = 0.0

    def _obs(self):
        return np.array([self.x, self.t / 40.0], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(action[0], -1, 1))
        self.x = float(np.clip(self.x + 0.2 * a, -2, 2))
        self.t += 1
        reward = -self.x**2
        terminated = self.terminate_at is not None and self.t >= self.terminate_at
        truncated = self.t >= 40
        return self._obs(), reward, terminated, truncated, {}


gym.register("dsact-test/Point-v0", entry_point=PointEnv, max_episode_steps=None)
gym.register("dsact-test/PointTerminating-v0", entry_point=PointEnv,
             kwargs={"terminate_at": 5})


class PixelPointEnv(PointEnv):
    """PointEnv seen as a ``size`` x ``size`` x 3 uint8 image (96: the smallest the paper's
    encoder takes): a bright column at the point's position, a row whose brightness is the
    time. Its observation at each step is a pure function of (x, t), so tests can check next
    frames."""

    def __init__(self, terminate_at: int | None = None, size: int = 96):
        super().__init__(terminate_at)
        self.size = size
        self.observation_space = gym.spaces.Box(0, 255, (size, size, 3), np.uint8)

    @staticmethod
    def render_state(x: float, t: int, size: int = 96) -> np.ndarray:
        img = np.zeros((size, size, 3), np.uint8)
        col = int(np.clip((x + 2.0) / 4.0 * (size - 1), 0, size - 1))
        img[:, max(col - 2, 0):col + 3, 0] = 255
        img[0:4, :, 1] = np.uint8(min(t, 40) * 6)
        return img

    def _obs(self):
        return self.render_state(self.x, self.t, self.size)


gym.register("dsact-test/PixelPoint-v0", entry_point=PixelPointEnv)
gym.register("dsact-test/PixelPointTerminating-v0", entry_point=PixelPointEnv,
             kwargs={"terminate_at": 5})
# the plumbing's tests on a small image through a small encoder (the paper's encoder and its
# 96x96 field have tests of their own): the same paths, a fraction of the compile and compute
gym.register("dsact-test/SmallPixelPointTerminating-v0", entry_point=PixelPointEnv,
             kwargs={"terminate_at": 5, "size": 24})
SMALL_IMG = (24, 24, 3)
SMALL_ENCODER = dict(conv_channels=(8, 16), conv_kernels=(4, 3), conv_strides=(2, 2))


class UnboundedEnv(PointEnv):
    def __init__(self):
        super().__init__()
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)


gym.register("dsact-test/Unbounded-v0", entry_point=UnboundedEnv)


@pytest.fixture
def tiny_hparams():
    """A fast configuration for end-to-end tests (small nets, short warm-up)."""
    return dict(hidden_sizes=(32, 32), batch_size=32, warmup=200, eval_every=10,
                eval_episodes=2, progress=False, tensorboard=False)


#: The longest groups of a cold run (``--durations``, 2-core AMD EPYC), handed out first so
#: that the run does not end on one of them while the other worker idles.
LONGEST_FIRST = ("test_docs", "ray", "test_suite", "test_compile_cache", "test_images",
                 "test_algorithm", "test_peers", "test_defaults_grid", "test_critic_gradient",
                 "test_checkpoint", "test_faults", "test_newer_surfaces", "test_registry")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``--dist loadgroup``), a file's tests run in one worker, so that a
    module-scoped fixture (a sweep, a trained model) is built once; and the tests that start a
    local Ray run in one worker, one after another, whatever their file: two Ray instances on
    a 2-core machine would each wait for the other's CPUs. The groups go out longest first
    (:data:`LONGEST_FIRST`), each file's tests in their own order."""
    groups = {}
    for item in items:
        ray = item.get_closest_marker("ray") is not None
        groups[item] = "ray" if ray else item.path.stem
        item.add_marker(pytest.mark.xdist_group(groups[item]))
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(groups[item], len(rank)))  # stable: order kept within


# --- where a cold run's time goes: compile seconds per test ----------------------------------
#: DSACT_TEST_COMPILE_REPORT=DIR writes, per worker, each test's in-process JAX compile
#: seconds (tracing, lowering and XLA's backend compile; subprocesses not counted) to
#: DIR/compile_<worker>.json: what to share or shrink when an empty compile cache makes the
#: suite slow.
_COMPILE_REPORT = os.environ.get("DSACT_TEST_COMPILE_REPORT")
_compile_seconds: dict[str, float] = {}
_current_test = ["(collection)"]

if _COMPILE_REPORT:
    import jax.monitoring

    def _count_compile(name, seconds, **_):
        if name.startswith("/jax/core/compile/"):
            key = _current_test[0]
            _compile_seconds[key] = _compile_seconds.get(key, 0.0) + seconds

    jax.monitoring.register_event_duration_secs_listener(_count_compile)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current_test[0] = item.nodeid
        yield
        _current_test[0] = "(between tests)"

    def pytest_sessionfinish(session, exitstatus):
        import json

        out = Path(_COMPILE_REPORT)
        out.mkdir(parents=True, exist_ok=True)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        ranked = dict(sorted(_compile_seconds.items(), key=lambda kv: -kv[1]))
        (out / f"compile_{worker}.json").write_text(json.dumps(ranked, indent=1))
