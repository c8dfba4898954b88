"""The newer features tried as a new user would -- forks from checkpoints, exports, sweeps,
wrapped envs, the runtime, the robot's paths, Ray addresses, the help -- each case with a test
that fails on the behaviour it replaced: nothing a user has is lost, no command hangs past
Ctrl-C, every message is one line in the words of the interface it came through."""

import json
import math
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT
from dsact.cli import build_parser, main
from dsact.config import ConfigError

from conftest import PointEnv, file_tree, refused

TINY = dict(hidden_sizes=(32, 32), batch_size=32, warmup=100, eval_every=5, eval_episodes=2,
            progress=False, tensorboard=False)
TINY_FLAGS = ["--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "100",
              "--eval-every", "5", "--eval-episodes", "2", "--no-tensorboard", "--no-progress"]


@pytest.fixture(scope="module")
def run_with_checkpoints(tmp_path_factory):
    """A finished tiny point-env run with checkpoints at 5 and 10: its directory."""
    run = tmp_path_factory.mktemp("ckpt") / "r"
    model = DSACT("dsact-test/Point-v0", seed=0, run_dir=run, checkpoint_every=5, **TINY)
    model.learn(iterations=10)
    model.close()
    return run


@pytest.fixture(scope="module")
def point_policy(run_with_checkpoints):
    return run_with_checkpoints / "policy_final.msgpack"


# --- 1. a fork never overwrites the run it reads from ------------------------------------------

def test_a_fork_with_overwrite_onto_its_own_source_run_is_refused(run_with_checkpoints, capsys):
    run = run_with_checkpoints
    before = file_tree(run)
    ckpt = run / "checkpoints" / "ckpt_000000005.msgpack"
    refused(capsys, ["train", "--init-from", str(ckpt), "--iterations", "2", *TINY_FLAGS,
                      "--out", str(run.parent), "--run-name", run.name, "--overwrite"],
             "holds", "ckpt_000000005.msgpack", "never its output")
    assert file_tree(run) == before  # every checkpoint, the log and the policies still there
    with pytest.raises(ConfigError, match="never its output"):
        DSACT.load(ckpt, run_dir=run, overwrite=True).learn(iterations=1)
    assert file_tree(run) == before


# --- 2. no command replaces a file without --overwrite ------------------------------------------

def test_export_refuses_to_replace_an_existing_default_output(point_policy, tmp_path, capsys):
    mine = tmp_path / "mine.msgpack"
    mine.write_bytes(point_policy.read_bytes())
    other = tmp_path / "mine.npz"
    other.write_bytes(b"another policy's export")
    refused(capsys, ["export", str(mine)], "mine.npz", "exists", "--overwrite")
    assert other.read_bytes() == b"another policy's export"
    refused(capsys, ["export", str(mine), "--out", str(other)], "exists", "--overwrite")
    assert main(["export", str(mine), "--overwrite"]) == 0
    assert other.read_bytes()[:2] == b"PK"  # now the export, as asked


def test_robot_eval_and_figures_refuse_to_replace_results(tmp_path, capsys):
    results = tmp_path / "existing.json"
    results.write_text("{\"mine\": 1}\n")
    base = ["robot", "eval", "--controller", "classical", "--scenarios", "1", "--no-progress"]
    refused(capsys, base + ["--out", str(results)], "existing.json", "--overwrite")
    assert results.read_text() == "{\"mine\": 1}\n"
    assert main(base + ["--out", str(results), "--overwrite"]) == 0
    assert json.loads(results.read_text())["scenarios"] == 1
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "trajectory.png").write_bytes(b"my figure")
    refused(capsys, ["robot", "figures", "--controller", "classical", "--out", str(figs)],
             "trajectory.png", "--overwrite")
    assert (figs / "trajectory.png").read_bytes() == b"my figure"


def test_eval_refuses_to_replace_a_video(point_policy, tmp_path, capsys):
    video = tmp_path / "drive.gif"
    video.write_bytes(b"my video")
    refused(capsys, ["eval", str(point_policy), "--episodes", "1", "--render-video",
                      str(video)], "drive.gif", "--overwrite")
    assert video.read_bytes() == b"my video"


# --- 3. the sweep's own flags are refused in --train-args ---------------------------------------

@pytest.mark.parametrize("flags,needle", [
    ("--seed 5", "--seeds"), ("--out elsewhere", "suite run --out"),
    ("--run-name x", "--run-name"), ("--resume runs/x", "--resume"), ("--env Hopper-v4", "--tasks"),
    ("--iterations 9", "--iterations"), ("--overwrite", "--overwrite")])
def test_suite_refuses_the_flags_the_sweep_sets_also_in_a_dry_run(flags, needle, tmp_path,
                                                                     capsys):
    refused(capsys, ["suite", "run", "benchmark", "--tasks", "Reacher", "--algos", "sac",
                      "--seeds", "1", "2", "--out", str(tmp_path / "s"), "--dry-run",
                      f"--train-args={flags}"], needle, "the sweep sets")
    assert not (tmp_path / "s").exists()


def test_suite_still_takes_the_flags_it_does_not_set(tmp_path, capsys):
    assert main(["suite", "run", "benchmark", "--tasks", "Reacher", "--algos", "sac",
                 "--seeds", "1", "2", "--out", str(tmp_path / "s"), "--dry-run",
                 "--train-args", "--batch-size 64 --checkpoint-every 100"]) == 0
    assert "Reacher__sac__s2" in capsys.readouterr().out


def test_the_suite_says_when_each_run_starts_and_where_it_stands(tmp_path):
    from dsact.experiments.suite import plan, run_sweep

    runs = plan("benchmark", ["Reacher"], ["sac"], [1], 30, 10,
                ["--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "100",
                 "--eval-episodes", "1", "--no-tensorboard"])
    lines: list[str] = []
    counts = run_sweep(runs, tmp_path / "s", log=lines.append, experiment="t", heartbeat_s=0.5)
    assert counts["started"] == 1
    assert any("starting" in line and "Reacher__sac__s1" in line for line in lines), lines
    assert any(line.lstrip().startswith("running") for line in lines), lines


# --- 4. evaluating on a wrapped training env does not move its statistics -----------------------

def test_evaluate_policy_freezes_the_statistics_of_the_env_it_is_given(tmp_path):
    from gymnasium.wrappers import NormalizeObservation

    from dsact import evaluate_policy

    env = NormalizeObservation(gym.make("Pendulum-v1"))
    model = DSACT(env, seed=0, run_dir=tmp_path / "run", **TINY)
    model.learn(iterations=5)
    count, mean = env.obs_rms.count, env.obs_rms.mean.copy()
    evaluate_policy(model.policy, env, n_eval_episodes=2)
    assert env.obs_rms.count == count and np.array_equal(env.obs_rms.mean, mean)
    assert env.update_running_mean  # training goes on updating them
    evaluate_policy(model, n_eval_episodes=1)  # the model's own env, frozen as well
    assert env.obs_rms.count == count
    model.save(tmp_path / "m.dsact")
    model.close()
    with pytest.raises(ConfigError, match="wrapped env instance.*the id Pendulum-v1"):
        DSACT.load(tmp_path / "m.dsact", env="Pendulum-v1")
    with pytest.raises(ConfigError, match="an env with no wrappers"):
        DSACT.load(tmp_path / "m.dsact", env=gym.make("Pendulum-v1"))
    DSACT.load(tmp_path / "m.dsact", env=NormalizeObservation(gym.make("Pendulum-v1")))


# --- 5. a huge observation gives an error, or (ONNX) a clipped input: never NaN -----------------

def test_huge_observations_give_an_error_or_a_finite_action_never_nan(tmp_path):
    onnxruntime = pytest.importorskip("onnxruntime")
    from dsact import load_policy
    from dsact.policy.export import export_npz, export_onnx
    from dsact.policy.runtime import OBS_LIMIT, NumpyPolicy, ObservationError

    model = DSACT("Pendulum-v1", seed=0, run_dir=tmp_path / "run", obs_norm=True, **TINY)
    model.learn(iterations=3)
    model.close()
    policy, _ = load_policy(tmp_path / "run" / "policy_final.msgpack")
    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    huge = np.array([3e38, 3e38, 0.0], np.float32)
    for act in (policy, runtime, model.policy):
        with pytest.raises(ObservationError, match=r"beyond \+-1e\+06.*flat index 0"):
            act(huge)
        assert np.all(np.isfinite(act(np.array([OBS_LIMIT, -OBS_LIMIT, 0.0], np.float32))))
    session = onnxruntime.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")))
    out = session.run(None, {"obs": huge[None]})[0]
    clipped = runtime(np.clip(huge, -OBS_LIMIT, OBS_LIMIT))
    assert np.all(np.isfinite(out)) and np.allclose(out[0], clipped, atol=1e-5)


def test_a_network_that_overflows_raises_instead_of_returning_nan():
    from dsact.policy.runtime import NumpyPolicy, ObservationError

    meta = {"activation": "relu", "act_low": [-1.0], "act_high": [1.0], "obs_dim": 2}
    first = (np.full((2, 4), 3e37, np.float32), np.zeros(4, np.float32))  # finite weights
    last = (np.array([[1.0], [-1.0], [1.0], [-1.0]], np.float32), np.zeros(1, np.float32))
    policy = NumpyPolicy([first, last], meta)
    assert np.all(np.isfinite(policy(np.array([1e-38, 0.0], np.float32))))
    with pytest.raises(ObservationError, match="overflowed"):
        policy(np.array([100.0, 100.0], np.float32))  # inf hidden units, inf - inf at the end


# --- 6. short robot paths are refused; JSON never holds NaN -------------------------------------

def test_a_path_too_short_for_the_scenario_is_refused(tmp_path, capsys):
    short = tmp_path / "short.json"
    short.write_text("[[0, 0], [1, 0]]")
    for cmd in (["robot", "eval", "--controller", "classical", "--scenarios", "1"],
                ["robot", "figures", "--controller", "classical", "--out", str(tmp_path / "f")]):
        refused(capsys, cmd + ["--path", str(short)], "1.00 m long", "at least 3.5 m")
    assert not (tmp_path / "f").exists()
    from dsact.envs.robot import MIN_PATH_LENGTH, MobileRobotEnv
    env = MobileRobotEnv(path=[[0, 0], [MIN_PATH_LENGTH, 0]])
    for seed in range(300):  # every scenario of the shortest path places its obstacle
        env.reset(seed=seed)
        o = env.obstacles[0]
        robot_then, _ = env.path.point_at(env.p.v_ref * o.t_appear)
        assert np.hypot(*(o.start - robot_then)) - env.p.robot_radius - o.radius >= 1.5


def test_results_with_no_success_are_valid_json(tmp_path, capsys):
    from dsact.runs.outputs import to_json

    text = to_json({"mean_time_to_complete_s": math.nan, "rates": [1.0, math.inf],
                    "nested": {"x": -math.inf}})
    assert json.loads(text) == {"mean_time_to_complete_s": None, "rates": [1.0, None],
                                "nested": {"x": None}}
    out = tmp_path / "r.json"
    # a drive that barely moves completes nothing: the mean time to complete is over no drive
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "1", "--json",
                 "--out", str(out), "--perturb", "speed_gain=0.001"]) == 0
    strict = dict(parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    printed = json.loads(capsys.readouterr().out, **strict)
    assert printed["mean_time_to_complete_s"] is None  # no drive completed
    assert json.loads(out.read_text(), **strict) == printed


# --- 7. a Ray address where no Ray head listens: seconds, one line; signals end a wait ----------

def test_a_ray_address_with_an_http_server_is_refused_in_seconds(tmp_path, capsys):
    pytest.importorskip("ray")
    import http.server

    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    t = time.perf_counter()
    try:
        refused(capsys, ["train", "--sampler", "ray", "--ray-address",
                          f"127.0.0.1:{server.server_address[1]}", "--iterations", "2",
                          *TINY_FLAGS, "--out", str(tmp_path)], "is no Ray head", "8265")
    finally:
        server.shutdown()
    assert time.perf_counter() - t < 30
    assert not list(tmp_path.iterdir())


_WAIT = textwrap.dedent("""
    import sys, time
    from dsact.sampling.ray_samplers import stoppable_wait
    print("waiting", flush=True)
    with stoppable_wait("joining the Ray cluster at x", float(sys.argv[1])):
        time.sleep(60)
""")


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "timeout"])
def test_a_wait_for_ray_ends_on_a_signal_or_its_time_limit_with_one_line(how):
    pytest.importorskip("ray")
    p = subprocess.Popen([sys.executable, "-c", _WAIT, "2" if how == "timeout" else "50"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "waiting"
    t = time.perf_counter()
    if how != "timeout":
        time.sleep(0.5)
        p.send_signal(getattr(signal, how))
    _, err = p.communicate(timeout=30)
    assert p.returncode == 2 and time.perf_counter() - t < 20
    want = "no answer within 2 s" if how == "timeout" else f"stopped by {how}"
    assert err.strip() == (f"dsact: error: {want} while joining the Ray cluster at x; nothing"
                           " was started")


# --- 8. durations must be finite; long commands show progress ----------------------------------

@pytest.mark.parametrize("argv", [
    ["bench", "learner", "--obs-dim", "3", "--act-dim", "1", "--seconds", "nan"],
    ["bench", "actor", "--obs-dim", "3", "--act-dim", "1", "--seconds", "inf"],
    ["bench", "actor", "--obs-dim", "3", "--act-dim", "1", "--seconds", "-1"],
    ["deploy", "run", "p.npz", "--seconds", "nan"], ["deploy", "run", "p.npz", "--hz", "nan"],
    ["robot", "eval", "--scenarios", "0"]])
def test_non_finite_or_non_positive_amounts_are_refused_at_once(argv, capsys):
    t = time.perf_counter()
    refused(capsys, argv, "must be a positive")
    assert time.perf_counter() - t < 5


def test_robot_eval_shows_a_progress_bar_unless_asked_not_to(capsys):
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "2"]) == 0
    assert "scenarios" in capsys.readouterr().err
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "2",
                 "--no-progress"]) == 0
    assert "scenarios" not in capsys.readouterr().err


# --- 10. a refused start leaves nothing; a discarded run does not claim to be kept --------------

def test_a_refused_start_leaves_no_lock_file_in_a_users_folder(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("my notes")
    refused(capsys, ["train", "--env", "dsact-test/Point-v0", "--iterations", "2", *TINY_FLAGS,
                      "--out", str(tmp_path), "--run-name", "mine"], "no dsact run")
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


class DivergingPointEnv(PointEnv):
    """Rewards that overflow the critic: training diverges before its first evaluation."""

    def step(self, action):
        obs, _, term, trunc, info = super().step(action)
        return obs, 3e38, term, trunc, info


gym.register("dsact-test/DivergingPoint-v0", entry_point=DivergingPointEnv)


def test_a_diverged_run_that_is_removed_says_so_and_the_command_can_run_again(tmp_path, capsys):
    argv = ["train", "--env", "dsact-test/DivergingPoint-v0", "--iterations", "50",
            "--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "100",
            "--eval-every", "50", "--eval-episodes", "1", "--no-tensorboard", "--no-progress",
            "--out", str(tmp_path), "--run-name", "r"]
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "training diverged" in err and "was removed" in err and "are kept" not in err, err
    assert not (tmp_path / "r").exists()


# --- 11. a missing extra and an ONNX file: one line naming what to do ---------------------------

def test_envpool_missing_is_one_line_naming_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "envpool", None)  # as if not installed
    refused(capsys, ["train", "--env", "Pendulum-v1", "--env-backend", "envpool",
                      "--iterations", "2", *TINY_FLAGS, "--out", str(tmp_path)],
             "pip install 'dsact[envpool]'")


def test_an_onnx_file_is_named_as_such_by_every_loader(point_policy, tmp_path, capsys):
    pytest.importorskip("onnx")
    from dsact import load_policy
    from dsact.runs.serialization import FileFormatError

    onnx_file = tmp_path / "p.onnx"
    assert main(["export", str(point_policy), "--out", str(onnx_file)]) == 0
    for argv in (["deploy", "run", str(onnx_file)], ["eval", str(onnx_file)]):
        line = refused(capsys, argv, "an ONNX model", "onnxruntime")
        assert "truncated" not in line
    # deploy bench times an ONNX file itself (in onnxruntime alone: tests/test_faults.py)
    with pytest.raises(FileFormatError, match="an ONNX model"):
        load_policy(onnx_file)


# --- 12. messages in the words of the interface used --------------------------------------------

def test_init_from_speaks_in_flags(run_with_checkpoints, point_policy, tmp_path, capsys):
    line = refused(capsys, ["train", "--init-from", str(point_policy), "--iterations", "2",
                             "--out", str(tmp_path)], "--init-from takes")
    assert "load_policy()" not in line
    ckpt = run_with_checkpoints / "checkpoints" / "ckpt_000000005.msgpack"
    line = refused(capsys, ["train", "--init-from", str(ckpt), "--env", "Pendulum-v1",
                             "--iterations", "2", "--out", str(tmp_path)], "--env has")
    assert "load()" not in line


def test_cli_messages_name_the_flag_given(point_policy, tmp_path, capsys):
    refused(capsys, ["train", "--sampler", "ray", "--num-samplers", "-2", "--iterations", "2",
                      "--out", str(tmp_path)], "num_samplers")
    base = ["robot", "eval", "--controller", "classical", "--scenarios", "1", "--perturb"]
    refused(capsys, base + ["action_delay=1.5"], "action_delay must be an integer")
    refused(capsys, base + ["obs_noise=0.1", "obs_noise=0.2"], "obs_noise twice")
    refused(capsys, ["robot", "figures", "--controller", "classical", "--out",
                      str(tmp_path / "nonexistent" / "figs")], "does not exist")
    assert not (tmp_path / "nonexistent").exists()
    refused(capsys, ["eval", str(point_policy), "--which", "best"], "--which best", "a file")


def test_the_sampler_hint_never_prints_an_empty_list():
    with pytest.raises(ConfigError) as err:
        from dsact.config import build_config
        build_config(protocol="sample-efficient", sampler="ray-async", num_samplers=2)
    assert "--num-samplers  " not in str(err.value)
    assert str(err.value).endswith("try --num-envs 2 --samples-per-iteration 2")


# --- 13. every command's flags say what they do and what they default to ------------------------

def _subparsers(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from ((f"{name} {n}".strip(), p) for n, p in _subparsers(sub))
                if not any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
                    yield name, sub


def test_every_flag_of_every_command_has_help_and_its_default_shown():
    from dsact.cli.common import HELP_FORMAT

    commands = dict(_subparsers(build_parser()))
    assert {"eval", "export", "robot eval", "robot figures", "deploy bench", "deploy run",
            "bench learner", "bench actor", "suite run"} <= set(commands)
    for name, parser in commands.items():
        for action in parser._actions:
            if action.dest == "help" or action.help == "==SUPPRESS==":
                continue
            assert action.help, f"dsact {name} {action.option_strings or action.dest}: no help"
        if name != "train":  # train's flags name their defaults in their own texts
            assert parser.formatter_class is HELP_FORMAT, f"dsact {name}: defaults not shown"
    text = " ".join(commands["robot eval"].format_help().split())
    assert "scenarios played, seeds FIRST_SEED, FIRST_SEED + 1, ... (default: 100)" in text
    assert "--json print the results as one JSON line --no-progress" in text  # no "default: False"
