"""Export for deployment: the numpy runtime and ONNX act as the JAX policy."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest

from dsact import registry
from dsact.cli import main
from dsact.config import build_config
from dsact.envs import EnvSpec
from dsact.policy.export import export_npz, export_onnx
from dsact.policy.jax_policy import Policy
from dsact.policy.runtime import NumpyPolicy, erf

OBS, ACT = 5, 3
LOW, HIGH = (-1.0, 0.0, -2.0), (1.0, 3.0, 0.5)  # asymmetric bounds


def _policy(algo, **kw):
    cfg = build_config(algo=algo, hidden_sizes=(64, 64), **kw)
    spec = EnvSpec("dsact-test/Export-v0", (OBS,), "float32", LOW, HIGH)
    learner = registry.make_algorithm(algo, cfg.algo, OBS, np.array(LOW), np.array(HIGH))
    actor = learner.init(jax.random.PRNGKey(7)).actor
    return Policy(learner, actor, spec, {"config": cfg.to_dict(), "env": spec.to_dict()})


def _obs(n=200):
    return (3.0 * np.random.default_rng(1).normal(size=(n, OBS))).astype(np.float32)


def test_the_numpy_erf_is_accurate():
    from scipy.special import erf as exact
    x = np.linspace(-8, 8, 20001)
    assert np.max(np.abs(erf(x) - exact(x))) < 2e-7


CASES = [("dsac-t", {}), ("sac", {}), ("rac-sac", {"rac_act_beta": 0.7}), ("td3", {}),
         ("ppo", {}), ("trpo", {}), ("dsac-t", {"activation": "relu"}),
         ("dsac-t", {"activation": "tanh"}), ("td3", {"activation": "elu"})]


@pytest.mark.parametrize("algo,kw", CASES, ids=[f"{a}{k}" for a, k in CASES])
def test_numpy_runtime_and_onnx_act_as_the_jax_policy(tmp_path, algo, kw):
    policy = _policy(algo, **kw)
    obs = _obs()
    want = policy(obs)
    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    np.testing.assert_allclose(runtime(obs), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(runtime(obs[0]), want[0], atol=1e-5, rtol=0)
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")),
                                   providers=["CPUExecutionProvider"])
    got = session.run(None, {"obs": obs})[0]
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    assert np.all(got >= np.array(LOW) - 1e-6) and np.all(got <= np.array(HIGH) + 1e-6)


@pytest.mark.parametrize("algo,kw", [("dsac-t", {}), ("td3", {"activation": "relu"}),
                                     ("rac-sac", {"rac_act_beta": 0.3}),
                                     ("sac", {"activation": "tanh"})])
def test_a_residual_actor_exports_with_its_blocks(tmp_path, algo, kw):
    policy = _policy(algo, actor_network="simba", actor_width=16, actor_blocks=2, **kw)
    rng = np.random.default_rng(5)  # trained-looking: the LayerNorms' scales and shifts too
    policy._params = jax.tree_util.tree_map(
        lambda a: a + 0.3 * rng.normal(size=a.shape).astype(np.float32), policy.actor)
    obs = _obs()
    want = policy(obs)
    path = export_npz(policy, tmp_path / "p.npz")
    runtime = NumpyPolicy.load(path)
    assert runtime.meta["version"] == 3 and len(runtime.residual) == 2 + 1  # + the final LN
    assert runtime.layers[0][0].shape == (OBS, 16)  # RAC-SAC's beta folded in here too
    np.testing.assert_allclose(runtime(obs), want, atol=1e-5, rtol=0)
    again = Policy.load(policy.save(tmp_path / "p.msgpack"))
    np.testing.assert_array_equal(again(obs), want)
    ort = pytest.importorskip("onnxruntime")
    for source in (policy, runtime):  # from the policy and from its npz
        session = ort.InferenceSession(str(export_onnx(source, tmp_path / "p.onnx")),
                                       providers=["CPUExecutionProvider"])
        np.testing.assert_allclose(session.run(None, {"obs": obs})[0], want, atol=1e-5, rtol=0)


def test_an_mlp_policy_is_still_written_as_the_first_format(tmp_path):
    runtime = NumpyPolicy.load(export_npz(_policy("dsac-t"), tmp_path / "p.npz"))
    assert runtime.meta["version"] == 1 and runtime.residual == []


def test_rac_beta_is_folded_into_the_first_layer(tmp_path):
    a, b = _policy("rac-sac", rac_act_beta=0.0), _policy("rac-sac", rac_act_beta=1.0)
    obs = _obs(20)
    ra = NumpyPolicy.load(export_npz(a, tmp_path / "a.npz"))
    rb = NumpyPolicy.load(export_npz(b, tmp_path / "b.npz"))
    assert ra.layers[0][0].shape == (OBS, 64)  # the runtime takes the observation only
    assert not np.allclose(ra(obs), rb(obs))  # and beta still matters
    np.testing.assert_allclose(rb(obs), b(obs), atol=1e-5)


def test_the_runtime_runs_without_jax(tmp_path):
    path = export_npz(_policy("dsac-t"), tmp_path / "p.npz")
    obs = _obs(4)
    np.save(tmp_path / "obs.npy", obs)
    # scipy and gymnasium hidden too: a numpy-only robot computer, where the runtime's GELU
    # takes the approximate erf and `import dsact` has no env ids to register
    code = ("import sys; sys.modules['jax'] = None; sys.modules['jaxlib'] = None\n"
            "sys.modules['scipy'] = None; sys.modules['gymnasium'] = None\n"
            "import numpy as np\n"
            "from dsact.policy.runtime import NumpyPolicy\n"
            f"p = NumpyPolicy.load({str(path)!r})\n"
            f"np.save({str(tmp_path / 'out.npy')!r}, p(np.load({str(tmp_path / 'obs.npy')!r})))\n"
            "print(sorted(m for m in sys.modules if m.startswith(('jax', 'dsact.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    # the lazy package, its aliases of the old module paths, the None stubs
    assert out.stdout.strip() == ("['dsact._moved', 'dsact.policy', 'dsact.policy.runtime',"
                                  " 'jax', 'jaxlib']")
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), _policy("dsac-t")(obs), atol=1e-5)


def test_the_runtime_erf_without_scipy_is_within_its_bound():
    from scipy.special import erf as exact

    from dsact.policy import runtime
    x = np.linspace(-6, 6, 20_001)
    assert np.abs(runtime.approximate_erf(x) - exact(x)).max() <= 1.5e-7  # A&S 7.1.26
    assert np.abs(runtime.approximate_erf(x) - exact(x)).max() > 0  # and is not scipy's
    np.testing.assert_array_equal(runtime.erf(x), exact(x))  # scipy's where it is installed


def test_the_runtime_refuses_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a dsact npz policy"):
        NumpyPolicy.load(tmp_path / "x.npz")
    runtime = NumpyPolicy.load(export_npz(_policy("td3"), tmp_path / "p.npz"))
    with pytest.raises(ValueError, match=r"expects \(5,\)"):
        runtime(np.zeros(4))


def test_export_and_deploy_bench_from_the_command_line(tmp_path, tiny_hparams, capsys):
    from dsact import DSACT
    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run", **tiny_hparams)
    m.learn(iterations=10)
    m.close()
    assert main(["export", str(tmp_path / "run")]) == 0
    runtime = NumpyPolicy.load(tmp_path / "run" / "policy_final.npz")
    obs = _obs(10)[:, :2]
    np.testing.assert_allclose(runtime(obs), m.predict(obs)[0], atol=1e-5)
    assert main(["export", str(tmp_path / "run"), "--which", "best", "--format", "npz",
                 "--out", str(tmp_path / "best.npz")]) == 0 and (tmp_path / "best.npz").is_file()
    capsys.readouterr()
    assert main(["deploy", "bench", str(tmp_path / "run"), "--calls", "1000", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert 0 < res["numpy_median_ms"] <= res["numpy_p99_ms"] <= res["numpy_max_ms"]
    if "onnx_p99_ms" in res:
        assert 0 < res["onnx_median_ms"] <= res["onnx_p99_ms"]
    assert main(["export", str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("algo,kw", [("dsac-t", {}), ("td3", {}), ("sac", {"encoder": "shared"})])
def test_image_policies_export_with_their_conv_encoder(tmp_path, algo, kw):
    """CarRacing-shaped policies: the npz carries the encoder, ONNX runs it as Conv nodes."""
    shape = (96, 96, 3)
    cfg = build_config(algo=algo, hidden_sizes=(32,), **kw)
    spec = EnvSpec("dsact-test/PixelExport-v0", shape, "uint8", (-1.0, -1.0), (1.0, 1.0))
    learner = registry.make_algorithm(algo, cfg.algo, shape, -np.ones(2), np.ones(2))
    actor = learner.init(jax.random.PRNGKey(3)).actor
    policy = Policy(learner, actor, spec, {"config": cfg.to_dict(), "env": spec.to_dict()})
    obs = np.random.default_rng(2).integers(0, 256, (6, *shape)).astype(np.float32)
    want = policy(obs)
    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    assert runtime.obs_shape == shape and len(runtime.conv) == 6
    np.testing.assert_allclose(runtime(obs), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(runtime(obs[0]), want[0], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"expects \(96, 96, 3\) or \(n, 96, 96, 3\)"):
        runtime(obs[0, :10])
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")),
                                   providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(None, {"obs": obs})[0], want, atol=1e-5, rtol=0)
