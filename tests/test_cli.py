"""The `dsact` command: errors are one line with exit code 2; train/eval/bench work."""

import json
import subprocess
import sys

import pytest

from dsact.cli import main


def _run(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "dsact", *args], capture_output=True, text=True,
                          timeout=timeout, cwd="/tmp")


@pytest.mark.parametrize("args,needle", [
    (["train", "--bogus-option", "1"], "unrecognized arguments"),
    (["train", "--env", "NoSuchEnv-v9"], "NoSuchEnv-v9"),
    (["train", "--env", "CartPole-v1", "--algo", "td3"], "td3 acts in a continuous action box"),
    (["train", "--env", "dsact-test/Unbounded-v0"], "unbounded action space"),
    (["train", "--iterations", "0"], "iterations must be a positive integer"),
    (["train", "--batch-size", "-3"], "batch_size must be a positive integer"),
    (["train", "--algo", "ppo9"], "unknown algo"),
    (["train", "--algo", "td3", "--xi", "5"], "td3 does not read --xi (xi) (a setting of dsac-t"),
    (["train", "--algo", "ppo", "--warmup", "5"], "it is an off-policy setting"),
    (["train", "--algo", "dsacv1", "--xi", "5"], "variance_adjustment is off"),
    (["train", "--critic-lr", "abc"], "invalid float value"),
    (["train", "--num-envs", "3"], "multiple of num_envs"),
    (["eval", "/nonexistent/run"], "does not exist"),
    (["bench", "learner", "--obs-dim", "0", "--act-dim", "2"], "--obs-dim: must be a positive integer"),
    (["bench", "learner", "--obs-dim", "3", "--act-dim", "2", "--algo", "ppo"], "on-policy"),
    (["bench", "actor", "--obs-dim", "3", "--act-dim", "2", "--env", "Nope-v0"], "Nope-v0"),
    (["suite", "run", "nonsense"], "unknown experiment"),
    (["suite", "run", "benchmark", "--tasks", "Pong"], "unknown task"),
    (["train", "--env-backend", "nope"], "env_backend must be gymnasium or envpool"),
    (["train", "--env", "dsact-test/PixelPoint-v0", "--algo", "ppo"], "flat observations"),
    (["train", "--encoder", "shared"], "apply to image observations"),
    (["suite", "report", "/nonexistent/sweep"], "not a directory"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle, capsys, tmp_path):
    code = main(args + (["--out", str(tmp_path)] if args[0] == "train" else []))
    err = capsys.readouterr().err
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("dsact: error:") and needle in lines[0], lines[0]


def test_bad_input_in_a_subprocess_has_no_traceback():
    p = _run("train", "--env", "CartPole-v1", "--algo", "td3", "--out", "/tmp/dsact-cli-test")
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert [line for line in p.stderr.splitlines() if line.startswith("dsact: error:")]


@pytest.mark.slow
def test_train_then_eval_and_render(tmp_path):
    out = tmp_path / "runs"
    p = _run("train", "--env", "Pendulum-v1", "--iterations", "20", "--warmup", "200",
             "--eval-every", "10", "--eval-episodes", "2", "--hidden-sizes", "32", "32",
             "--batch-size", "32", "--out", str(out), "--run-name", "cli", "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "final eval return" in p.stdout
    # the final checkpoint is announced with its size and the buffer it holds (200 + 20 * 20)
    assert "with the replay buffer (600 transitions)" in p.stdout and " MB " in p.stdout
    run = out / "cli"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["run"]["iterations"] == 20 and cfg["algo"]["hidden_sizes"] == [32, 32]
    p = _run("eval", str(run), "--episodes", "2", "--json", "--render-video", str(tmp_path / "v.gif"))
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[0])
    assert res["episodes"] == 2 and len(res["returns"]) == 2
    assert (tmp_path / "v.gif").stat().st_size > 1000
    # --video-steps records the episode's first N steps only (every second frame in the GIF)
    from PIL import Image
    assert main(["eval", str(run), "--episodes", "1", "--render-video", str(tmp_path / "short.gif"),
                 "--video-steps", "10"]) == 0
    with Image.open(tmp_path / "short.gif") as gif:
        assert gif.n_frames == 5
    with Image.open(tmp_path / "v.gif") as gif:
        assert gif.n_frames == 100  # Pendulum's 200 steps


def test_eval_refuses_a_corrupted_policy(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "policy_final.msgpack").write_bytes(b"\x93\x01\x02garbage")
    assert main(["eval", str(run)]) == 2


@pytest.mark.slow
def test_bench_learner_json(capsys):
    assert main(["bench", "learner", "--obs-dim", "5", "--act-dim", "2", "--seconds", "1",
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip())
    for k in ("iterations_per_s", "updates_per_s", "matmul_gflops", "flops_per_iteration",
              "roofline_fraction"):
        assert res[k] > 0, k
    assert res["roofline_fraction"] == pytest.approx(
        res["iterations_per_s"] * res["flops_per_iteration"] / (res["matmul_gflops"] * 1e9), rel=0.02)
    # the FLOP count is that of the matmuls JAX traces for the update (actor step every 2nd)
    assert res["flops_per_iteration"] == _traced_matmul_flops(5, 2, 256)
    assert res["steal_fraction"] is None or 0 <= res["steal_fraction"] <= 1


def test_steal_fraction_is_the_stolen_share_of_the_ticks_between_readings(tmp_path):
    from dsact import bench

    stat = tmp_path / "stat"
    stat.write_text("cpu  10 20 30 40 50 60 70 80 90 100\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    assert bench.cpu_ticks(str(stat)) == (80, 360)  # steal is the 8th; guest time not added
    assert bench.cpu_ticks(str(tmp_path / "missing")) is None
    assert bench.steal_fraction((100, 1000), (130, 1200)) == pytest.approx(0.15)
    assert bench.steal_fraction((100, 1000), (100, 1000)) is None  # no time passed
    assert bench.steal_fraction(None, (1, 2)) is None
    ticks = bench.cpu_ticks()
    if ticks is not None:  # Linux
        assert 0 <= ticks[0] <= ticks[1]


def _traced_matmul_flops(obs_dim, act_dim, batch):
    """2 x M x N x K of every dot_general in the jaxpr of DSAC-T's update, averaged over the
    two positions of the policy-delay cycle: an independent count of what bench reports."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dsact.algos import DSAC, Batch
    from dsact.config import build_config

    algo = DSAC(build_config(algo="dsac-t").algo, obs_dim, -np.ones(act_dim), np.ones(act_dim))
    state = algo.init(jax.random.PRNGKey(0))
    z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    b = Batch(z(batch, obs_dim), z(batch, act_dim), z(batch), z(batch, obs_dim), z(batch))

    def count(jaxpr):
        total = 0
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                (contract, _), _ = eqn.params["dimension_numbers"]
                k = int(np.prod([eqn.invars[0].aval.shape[i] for i in contract]))
                total += 2 * int(np.prod(eqn.outvars[0].aval.shape)) * k
            for p in eqn.params.values():
                inner = getattr(p, "jaxpr", p)
                if hasattr(inner, "eqns"):
                    total += count(inner)
        return total

    per_phase = [count(jax.make_jaxpr(lambda s, x, p=p: algo._step(s, x, phase=p))(state, b).jaxpr)
                 for p in (0, 1)]
    return int(sum(per_phase) / 2)


def test_train_help_shows_every_flag_with_its_docstring(capsys):
    from dsact.config import RunConfig, algo_config_classes, field_docs
    import dataclasses

    with pytest.raises(SystemExit) as info:
        main(["train", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "algorithm settings (the DSAC family (dsac-t, dsacv1" in text
    assert "on-policy run: how the on-policy algorithms collect their batches (ppo, trpo)" in text
    assert "off-policy run: sampling and evaluation on Ray actors (dsac-t," in text
    for cls in [RunConfig, *algo_config_classes()]:
        for f in dataclasses.fields(cls):
            if f.name in ("progress", "tensorboard", "algo"):
                continue  # --no-progress / --no-tensorboard; --algo lists the registry
            flag = "--" + f.name.replace("_", "-")
            assert flag in text, flag
            doc = field_docs(cls)[f.name]
            assert doc[:40] in text, (flag, doc)
    assert "dsacv1 (DSACv1: one distribution" in text
