"""What a user's mistake or a machine's fault costs: one line and exit 2, never a file lost,
half-written or silently wrong. Sweeps that would remove what they cannot rebuild, flags that
would change an experiment under its name, run names that escape --out, a full disk under
every writer, NaN through the ONNX export, unbounded robot paths, settings nothing reads."""

import json
import os
import resource
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsact.cli import main
from dsact.config import ConfigError

from conftest import file_tree, refused

ROOT = Path(__file__).resolve().parents[1]
ROBOT_POLICY = ROOT / "policies" / "MobileRobot-v2_dsac-t.msgpack"


# --- a sweep never removes what it cannot rebuild ---------------------------------------------

def _finished_run(run: Path, iterations: int, env_id: str = "Reacher-v5", algo: str = "sac",
                  seed: int = 1) -> None:
    """A run directory as a finished run leaves it, without its checkpoints (deleted to free
    disk): config.json, progress.csv to ``iterations``, the final policy."""
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"run": {
        "env_id": env_id, "algo": algo, "seed": seed, "reward_scale": 1.0,
        "iterations": iterations}, "algo": {}}))
    (run / "progress.csv").write_text(
        "iteration,env_steps,wall_s,eval_s,eval_return_mean,eval_return_std\n"
        f"{iterations // 2},{iterations // 2},1.0,0.1,-9.0,1.0\n"
        f"{iterations},{iterations},2.0,0.1,-5.0,1.0\n")
    (run / "policy_final.msgpack").write_bytes(b"policy")


def _sweep(tmp_path, *extra) -> list[str]:
    return ["suite", "run", "benchmark", "--tasks", "Reacher", "--algos", "sac", "--seeds", "1",
            "--eval-every", "10", "--out", str(tmp_path / "s"), *extra]


def test_a_sweep_refuses_to_restart_a_finished_run_whose_checkpoints_are_gone(tmp_path, capsys):
    run = tmp_path / "s" / "runs" / "Reacher__sac__s1"
    _finished_run(run, 20)
    before = file_tree(run)
    assert main(_sweep(tmp_path, "--iterations", "30", "--dry-run")) == 0
    out = capsys.readouterr().out
    assert "partial" in out and "a run finished at iteration 20" in out and "--overwrite" in out
    refused(capsys, _sweep(tmp_path, "--iterations", "30"), str(run),
             "a run finished at iteration 20", "Nothing was changed", "--overwrite")
    assert file_tree(run) == before and not (tmp_path / "s" / "sweep.json").exists()
    (run / "NOTES.txt").write_text("my notes")  # a user's file: --overwrite does not remove it
    before = file_tree(run)
    refused(capsys, _sweep(tmp_path, "--iterations", "30", "--overwrite"), "NOTES.txt",
             "move those files away")
    assert file_tree(run) == before


def test_a_finished_run_missing_its_curve_gets_it_from_a_rerun(tmp_path):
    from dsact.experiments.suite import plan, run_sweep

    runs = plan("benchmark", ["Reacher"], ["sac"], [1], 20, 10, [])
    run = runs[0].run_dir(tmp_path)
    _finished_run(run, 20)
    counts = run_sweep(runs, tmp_path, log=lambda *a: None)
    assert counts["skipped"] == 1 and (run / "learning_curve.png").stat().st_size > 1000


# --- --train-args cannot change what the experiment fixes -------------------------------------

def test_train_args_cannot_change_the_experiments_own_settings(tmp_path, capsys):
    sweep = ["suite", "run", "mujoco-100k", "--tasks", "Hopper", "--seeds", "1", "--dry-run",
             "--out", str(tmp_path / "s")]
    refused(capsys, [*sweep, "--train-args", "--protocol paper"], "--protocol",
             "the experiment sets", "--protocol fast")
    refused(capsys, [*sweep, "--train-args", "--eval-episodes 3"], "--eval-episodes")
    # the form cli.md prints, with one flag; and a flag the experiment leaves to the user
    assert main([*sweep, "--train-args", "--no-tensorboard"]) == 0
    assert main([*sweep, "--train-args", "--checkpoint-every 2000 --batch-size 64"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "Hopper-v4, dsac-t, seed 1, 100,000 iterations" in line and "--protocol fast" in line
    assert main([*sweep, "--jobs", str(len(os.sched_getaffinity(0)) + 1)]) == 0
    assert "are not pinned" in capsys.readouterr().err


# --- run names are one directory under --out ---------------------------------------------------

@pytest.mark.parametrize("name", ["../escape", "/abs/path", "a/b", "", ".", ".."])
def test_a_run_name_is_one_directory_under_out(name, tmp_path, capsys):
    out = tmp_path / "out"
    refused(capsys, ["train", "--env", "Pendulum-v1", "--iterations", "1", "--out", str(out),
                      "--run-name", name], "run_name must be one directory name")
    assert list(tmp_path.iterdir()) == []  # nothing written, inside --out or beside it


# --- a full disk under every writer: one line, exit 2, no partial file ------------------------

def _with_file_size_limit(limit: int, argv: list[str], cwd: Path):
    """``dsact ARGV`` where no file may grow past ``limit`` bytes (writes past it fail with
    EFBIG, as on a full disk)."""
    def limit_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return subprocess.run([sys.executable, "-m", "dsact", *argv], capture_output=True,
                          text=True, cwd=cwd, preexec_fn=limit_files, timeout=300)


@pytest.mark.parametrize("argv,written", [
    (["export", str(ROBOT_POLICY), "--out", "p.npz"], "p.npz"),
    (["export", str(ROBOT_POLICY), "--format", "onnx", "--out", "p.onnx"], "p.onnx"),
    (["robot", "figures", "--controller", "classical", "--out", "figs"], "figs"),
    (["robot", "eval", "--controller", "classical", "--scenarios", "1", "--no-progress",
      "--out", "r.json"], "r.json")])
def test_a_full_disk_costs_one_line_and_leaves_no_partial_file(argv, written, tmp_path):
    if written == "figs":
        (tmp_path / "figs").mkdir()
    p = _with_file_size_limit(200 if written == "r.json" else 2000, argv, tmp_path)
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert p.returncode == 2, p.stderr[-2000:]
    assert len(lines) == 1 and "could not write" in lines[0] and "File too large" in lines[0]
    left = [f for f in tmp_path.rglob("*") if f.is_file()]
    assert left == [], left  # neither a truncated output nor a temp file


# --- ONNX refuses NaN, as the other runtimes do ------------------------------------------------

def test_the_onnx_export_fails_on_a_nan_observation_instead_of_acting(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from dsact.policy.export import export_onnx, load_any

    path = export_onnx(load_any(ROBOT_POLICY), tmp_path / "p.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = np.zeros((3, session.get_inputs()[0].shape[1]), np.float32)
    assert np.isfinite(session.run(None, {"obs": obs})[0]).all()
    obs[1, 2] = np.nan
    with pytest.raises(Exception, match="observation_has_nan_refused"):
        session.run(None, {"obs": obs})
    obs[1, 2] = np.inf  # beyond the limit: clipped to it, as documented
    assert np.isfinite(session.run(None, {"obs": obs})[0]).all()


def test_deploy_bench_times_an_onnx_file(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    from dsact.policy.export import export_onnx, load_any

    path = export_onnx(load_any(ROBOT_POLICY), tmp_path / "p.onnx")
    assert main(["deploy", "bench", str(path), "--calls", "1000", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["obs_dim"] == 13 and res["act_dim"] == 2 and res["onnx_p99_ms"] > 0
    assert res["env_id"] == "dsact/MobileRobot-v2" and "numpy_p99_ms" not in res


# --- bounded input -----------------------------------------------------------------------------

def test_a_robot_path_of_kilometres_is_refused_at_once(tmp_path, capsys):
    long = tmp_path / "long.json"
    long.write_text("[[0, 0], [1e9, 0]]")
    refused(capsys, ["robot", "eval", "--path", str(long), "--scenarios", "1"],
             "1,000,000,000.0 m long", "at most 100 m")
    many = tmp_path / "many.json"
    many.write_text(json.dumps([[0.001 * i, 0.0] for i in range(20_001)]))
    refused(capsys, ["robot", "eval", "--path", str(many)], "at most 10,000 points")


# --- every algorithm built is checked, not only those dsact train builds -----------------------

def test_an_algorithm_built_directly_gets_the_observation_checks():
    from dsact import registry
    from dsact.config import build_config

    image = (96, 96, 3)
    with pytest.raises(ConfigError, match="flat"):
        registry.make_algorithm("dsac-t", build_config(obs_norm=True).algo, image, [-1.0], [1.0])
    with pytest.raises(ConfigError, match="ppo takes flat observations"):
        registry.make_algorithm("ppo", build_config(algo="ppo").algo, image, [-1.0], [1.0])
    registry.make_algorithm("dsac-t", build_config().algo, image, [-1.0], [1.0])  # fine


# --- discrete actions: settings nothing reads, targets nothing can meet ------------------------

@pytest.mark.parametrize("flags,needle", [
    (["--log-std-min", "-5"], "log_std_min clamps"), (["--log-std-max", "1"], "log_std_max"),
    (["--target-entropy", "5"], "at most log 2 = 0.693"),
    (["--actor-zero-mean"], "actor_zero_mean zeroes the tanh-Gaussian actor")])
def test_discrete_settings_that_nothing_reads_or_that_cannot_be_met(flags, needle, tmp_path,
                                                                     capsys):
    refused(capsys, ["train", "--env", "CartPole-v1", *flags, "--iterations", "1",
                      "--out", str(tmp_path / "o")], needle)
    assert not (tmp_path / "o").exists()


# --- the old module paths and the env ids, as a user's script imports them ---------------------

def test_the_old_module_paths_still_import_with_a_deprecation_warning():
    import dsact.policy.runtime

    sys.modules.pop("dsact.runtime", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from dsact.runtime import NumpyPolicy
    assert NumpyPolicy is dsact.policy.runtime.NumpyPolicy
    assert any(issubclass(w.category, DeprecationWarning) and "dsact.policy.runtime"
               in str(w.message) for w in caught)


def test_import_dsact_registers_its_envs_with_gymnasium():
    code = ("import dsact, gymnasium as gym, sys; e = gym.make('dsact/MobileRobot-v2');"
            " print(e.observation_space.shape, 'jax' in sys.modules)")
    p = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True,
                       text=True, timeout=120, cwd="/tmp")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["(13,)", "False"]  # and JAX is still not imported


# --- messages that send the user to a flag that exists -----------------------------------------

def test_a_read_only_run_directory_on_resume_names_what_works(tmp_path, monkeypatch):
    import errno

    from dsact.runs import rundir

    run = tmp_path / "run"
    run.mkdir()
    real_open = os.open

    def read_only(path, *a, **k):
        if str(path).endswith(rundir.LOCK_NAME):
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_open(path, *a, **k)
    monkeypatch.setattr(rundir.os, "open", read_only)
    with pytest.raises(ConfigError, match="make it writable, or continue a copy with `dsact"
                                          " train --init-from") as e:
        rundir.claim(run, "resume")
    assert "--out" not in str(e.value).split("--init-from")[0]  # no flag --resume refuses


def test_bench_learner_takes_minatars_encoder(capsys, monkeypatch):
    import dsact.bench

    seen = {}

    def bench_learner(obs, act_dim, seconds, algo, batch_size, **overrides):
        from dsact.config import build_config

        seen.update(overrides)
        dsact.registry.make_algorithm(algo, build_config(algo=algo, **overrides).algo, obs,
                                      [-1.0] * act_dim, [1.0] * act_dim)  # builds, as timed
        return {"algo": algo}
    monkeypatch.setattr(dsact.bench, "bench_learner", bench_learner)
    monkeypatch.setattr(dsact.bench, "format_result", lambda res, as_json: json.dumps(res))
    assert main(["bench", "learner", "--obs-shape", "10", "10", "4", "--act-dim", "3",
                 "--conv-channels", "16", "--conv-kernels", "3", "--conv-strides", "1"]) == 0
    assert seen == {"conv_channels": (16,), "conv_kernels": (3,), "conv_strides": (1,)}
    capsys.readouterr()
    refused(capsys, ["bench", "learner", "--obs-dim", "4", "--act-dim", "1",
                      "--conv-channels", "16"], "give --obs-shape")
    refused(capsys, ["bench", "learner", "--obs-shape", "10", "10", "4", "--act-dim", "1"],
             "too small for the conv encoder")


def test_loop_breakdown_names_a_missing_peer_package_in_one_line(tmp_path):
    shim = tmp_path / "shim"
    shim.mkdir()  # a sitecustomize that hides SBX, as on a machine without the bench extra
    (shim / "sitecustomize.py").write_text(
        "import importlib.util as u\n_find = u.find_spec\n"
        "u.find_spec = lambda name, *a: None if name == 'sbx' else _find(name, *a)\n")
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks/loop_breakdown.py"), "--runs",
                        "sbx-sac", "--envs", "Pendulum-v1"], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(shim)})
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "sbx-rl is not installed (for sbx-sac)" in p.stderr.strip().splitlines()[-1]


# --- the one loader: which file of a run, and the observation bound on both sides --------------

def test_which_best_opens_the_best_policy_and_the_bound_holds_below_zero(tmp_path):
    from dsact.policy.export import export_npz, load_any
    from dsact.policy.runtime import NumpyPolicy, ObservationError

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / "policy_final.msgpack").write_bytes(ROBOT_POLICY.read_bytes())
    (run / "policy_best.msgpack").write_bytes(
        (ROOT / "policies" / "MobileRobot-v0_dsac-t.msgpack").read_bytes())
    assert load_any(run).spec.env_id == "dsact/MobileRobot-v2"
    assert load_any(run, "best").spec.env_id == "dsact/MobileRobot-v0"
    policy = load_any(run)
    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    for value in (3e38, -3e38, 2e6, -2e6):
        obs = np.zeros(13, np.float32)
        obs[4] = value
        for act in (policy, runtime):
            with pytest.raises(ObservationError, match=r"beyond \+-1e\+06.*flat index 4"):
                act(obs)


def test_a_run_input_reached_by_a_link_or_a_relative_path_is_still_inside_the_run(
        tmp_path, monkeypatch):
    from dsact.runs import rundir

    run = tmp_path / "out" / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    ckpt = run / "checkpoints" / "ckpt_000000010.msgpack"
    ckpt.write_bytes(b"checkpoint")
    link = tmp_path / "elsewhere.msgpack"
    link.symlink_to(ckpt)
    monkeypatch.chdir(tmp_path / "out")
    for given in (link, Path("run/checkpoints/ckpt_000000010.msgpack"),
                  Path("../out/run/checkpoints/../checkpoints/ckpt_000000010.msgpack")):
        for mode in ("new", "overwrite"):
            with pytest.raises(ConfigError, match="which this command reads"):
                rundir.claim(Path("run"), mode, inputs=(given,))
    assert ckpt.read_bytes() == b"checkpoint" and (run / "config.json").is_file()


def test_every_statistics_wrapper_is_frozen_while_a_policy_plays_and_restored_after():
    import gymnasium as gym
    from gymnasium.wrappers import NormalizeObservation, NormalizeReward

    from dsact import evaluate_policy
    from dsact.policy.export import load_any

    env = NormalizeReward(NormalizeObservation(NormalizeObservation(
        gym.make("dsact/MobileRobot-v2"))))
    inner, outer = env.env.env, env.env
    before = [(w.obs_rms.count, w.obs_rms.mean.copy()) for w in (inner, outer)]
    reward_count = env.return_rms.count
    inner.update_running_mean = False  # the user's own switch, as they left it
    evaluate_policy(load_any(ROBOT_POLICY), env, n_eval_episodes=1)
    for w, (count, mean) in zip((inner, outer), before):
        assert w.obs_rms.count == count and np.array_equal(w.obs_rms.mean, mean)
    assert env.return_rms.count == reward_count
    assert (inner.update_running_mean, outer.update_running_mean, env.update_running_mean) == (
        False, True, True)  # each switch as it was
