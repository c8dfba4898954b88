"""Nothing a user owns is overwritten, every command fails in one line, wrapped envs are
evaluated as trained: the cases found by trying dsact as a new user, one test (or a few) each."""

import json
import re
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT
from dsact.cli import main
from dsact.config import ConfigError, build_config

from conftest import PointEnv

TINY = dict(hidden_sizes=(32, 32), batch_size=32, warmup=100, eval_every=5, eval_episodes=2,
            progress=False, tensorboard=False)
TINY_FLAGS = ["--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "100",
              "--eval-every", "5", "--eval-episodes", "2", "--no-tensorboard", "--no-progress"]


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("dsact: error:"), lines[0]
    return lines[0]


def _refused(capsys, argv, *needles) -> str:
    """``dsact ARGV`` exits 2 with one error line holding every needle; returns the line."""
    capsys.readouterr()
    assert main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    for needle in needles:
        assert needle in line, line
    return line


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock"}


@pytest.fixture(scope="module")
def point_run(tmp_path_factory):
    """A finished tiny run on the point env: its directory."""
    run = tmp_path_factory.mktemp("point") / "run"
    model = DSACT("dsact-test/Point-v0", seed=0, run_dir=run, **TINY)
    model.learn(iterations=10)
    model.close()
    return run


@pytest.fixture(scope="module")
def robot_policy(tmp_path_factory):
    """An untrained robot policy file (right shapes, any actions)."""
    import jax

    from dsact import registry
    from dsact.envs import EnvSpec
    from dsact.envs.robot import MobileRobotEnv
    from dsact.policy.jax_policy import Policy

    env = MobileRobotEnv()
    n = env.observation_space.shape[0]
    cfg = build_config(env_id="dsact/MobileRobot-v0", hidden_sizes=(32, 32))
    spec = EnvSpec("dsact/MobileRobot-v0", (n,), "float32", tuple(env.action_space.low.tolist()),
                   tuple(env.action_space.high.tolist()))
    algo = registry.make_algorithm("dsac-t", cfg.algo, n, env.action_space.low,
                                   env.action_space.high)
    policy = Policy(algo, algo.init(jax.random.PRNGKey(0)).actor, spec,
                    {"config": cfg.to_dict(), "env": spec.to_dict()})
    return policy.save(tmp_path_factory.mktemp("robot") / "robot.msgpack")


# --- 1. export never replaces its input; the extension matches the format --------------------

def test_export_onto_its_own_input_is_refused_and_the_policy_stays(robot_policy, tmp_path, capsys):
    before = robot_policy.read_bytes()
    _refused(capsys, ["export", str(robot_policy), "--out", str(robot_policy)], "is the input")
    link = tmp_path / "link.msgpack"  # the same file under another name
    link.symlink_to(robot_policy)
    _refused(capsys, ["export", str(link), "--out", str(robot_policy)], "is the input")
    assert robot_policy.read_bytes() == before


def test_an_extension_that_contradicts_the_format_is_refused(robot_policy, tmp_path, capsys):
    _refused(capsys, ["export", str(robot_policy), "--format", "onnx", "--out",
                      str(tmp_path / "robot.npz")], "must end in .onnx (--format onnx)")
    _refused(capsys, ["export", str(robot_policy), "--out", str(tmp_path / "robot.msgpack2")],
             "must end in .npz")
    assert not list(tmp_path.iterdir())
    # without --format, the extension chooses it
    assert main(["export", str(robot_policy), "--out", str(tmp_path / "r.onnx")]) == 0
    assert (tmp_path / "r.onnx").read_bytes()[:2] != b"PK"  # ONNX, not an npz archive
    pytest.importorskip("onnx").load(str(tmp_path / "r.onnx"))


def test_an_onnx_file_named_npz_gets_a_message_without_pickle_advice(robot_policy, tmp_path, capsys):
    fake = tmp_path / "robot.npz"
    assert main(["export", str(robot_policy), "--out", str(tmp_path / "r.onnx")]) == 0
    fake.write_bytes((tmp_path / "r.onnx").read_bytes())
    line = _refused(capsys, ["robot", "eval", str(fake), "--scenarios", "1"], "robot.npz",
                    "ONNX")
    assert "pickle" not in line


# --- 2. a folder that is not a run, or holds a user's files, is never cleared ----------------

def _user_folder(root: Path) -> Path:
    folder = root / "dummy"
    (folder / "sub").mkdir(parents=True)
    (folder / "notes.txt").write_text("my notes")
    (folder / "sub" / "data.csv").write_text("1,2\n")
    return folder


def test_a_folder_of_user_files_is_not_a_run_and_overwrite_keeps_them(tmp_path, capsys):
    folder = _user_folder(tmp_path)
    before = _tree(folder)
    base = ["train", "--env", "dsact-test/Point-v0", "--iterations", "2", *TINY_FLAGS,
            "--out", str(tmp_path), "--run-name", "dummy"]
    line = _refused(capsys, base, "no dsact run", "notes.txt")
    assert "--overwrite" not in line and "--resume" not in line
    _refused(capsys, base + ["--overwrite"], "no dsact run")
    assert _tree(folder) == before


def test_overwrite_of_a_run_that_holds_a_user_file_is_refused(point_run, tmp_path, capsys):
    import shutil
    run = tmp_path / "run"
    shutil.copytree(point_run, run)
    (run / "notes.txt").write_text("my notes")
    before = _tree(run)
    _refused(capsys, ["train", "--env", "dsact-test/Point-v0", "--iterations", "2", *TINY_FLAGS,
                      "--out", str(tmp_path), "--run-name", "run", "--overwrite"],
             "files a run does not write", "notes.txt")
    assert _tree(run) == before
    with pytest.raises(ConfigError, match="notes.txt"):
        DSACT("dsact-test/Point-v0", run_dir=run, overwrite=True, **TINY).learn(iterations=1)
    assert _tree(run) == before


# --- 3. stateful observation wrappers: evaluated with the training statistics, recorded -------

def test_normalize_observation_is_evaluated_with_the_training_statistics_frozen(tmp_path, capsys):
    from gymnasium.wrappers import NormalizeObservation

    env = NormalizeObservation(gym.make("Pendulum-v1"))
    model = DSACT(env, seed=0, run_dir=tmp_path / "run", **TINY)
    model.learn(iterations=10)
    evaluator = model._trainer.evaluator
    for copy in evaluator.envs:
        norm = copy
        while not isinstance(norm, NormalizeObservation):
            norm = norm.env
        assert norm.obs_rms is env.obs_rms  # the training statistics, not its own
        assert norm.update_running_mean is False
    count = env.obs_rms.count
    evaluator.run(lambda obs: np.zeros((len(obs), 1), np.float32))
    assert env.obs_rms.count == count  # evaluation does not move them
    model.close()
    meta = json.loads(json.dumps(model.policy.meta))
    assert meta["env"]["wrappers"] == ["NormalizeObservation"]
    # dsact eval cannot rebuild the wrapper's state: it says so instead of playing the bare env
    _refused(capsys, ["eval", str(tmp_path / "run"), "--episodes", "1"], "NormalizeObservation",
             "cannot be rebuilt")
    model.save(tmp_path / "m.dsact")
    with pytest.raises(ConfigError, match="wrapped env instance"):
        DSACT.load(tmp_path / "m.dsact")


def test_normalize_reward_and_unrecorded_wrappers_are_refused_before_anything_starts(tmp_path):
    from gymnasium.wrappers import NormalizeReward

    with pytest.raises(ConfigError, match="NormalizeReward"):
        DSACT(NormalizeReward(gym.make("Pendulum-v1")), run_dir=tmp_path / "a",
              **TINY).learn(iterations=1)

    class Shift(gym.ObservationWrapper):  # records no constructor arguments
        def observation(self, obs):
            return obs + 1.0

    with pytest.raises(ConfigError, match="eval_env="):
        DSACT(Shift(gym.make("Pendulum-v1")), run_dir=tmp_path / "b", **TINY).learn(iterations=1)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# --- 4, 5. the warm-up: never silently more env steps than asked; the banner says what is used --

def test_a_budget_below_the_warm_up_is_refused_before_the_run_starts(tmp_path):
    model = DSACT("Pendulum-v1", run_dir=tmp_path / "run", progress=False, tensorboard=False)
    with pytest.raises(ConfigError, match=r"total_timesteps=2,000 is less than the 10,000 env"
                                          r" steps of warm-up"):
        model.learn(total_timesteps=2000)
    assert not (tmp_path / "run").exists()
    model = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "ok", **TINY)
    model.learn(total_timesteps=150)  # warm-up 100, then 3 iterations of 20 env steps
    assert model.num_timesteps == 160
    model.close()


def test_the_banner_says_the_warm_up_used_and_why(tmp_path, capsys):
    assert main(["train", "--env", "dsact-test/Point-v0", "--iterations", "2", *TINY_FLAGS,
                 "--warmup", "10", "--out", str(tmp_path), "--run-name", "r"]) == 0
    out = capsys.readouterr().out
    assert "warm-up 32: --warmup 10 raised to one minibatch (--batch-size 32)" in out, out


# --- 6. a deployed policy refuses non-finite observations ---------------------------------------

def test_policies_refuse_nan_and_inf_observations(point_run, tmp_path):
    from dsact import load_policy
    from dsact.policy.export import export_npz
    from dsact.policy.runtime import NumpyPolicy, ObservationError

    policy, _ = load_policy(point_run / "policy_final.msgpack")
    runtime = NumpyPolicy.load(export_npz(policy, tmp_path / "p.npz"))
    for act in (policy, runtime):
        with pytest.raises(ObservationError, match=r"1 non-finite value\(s\).*flat index 0"):
            act(np.array([np.nan, 0.0], np.float32))
        with pytest.raises(ValueError, match="non-finite"):
            act(np.array([[0.0, 0.0], [0.0, np.inf]], np.float32))
        assert np.all(np.isfinite(act(np.zeros(2, np.float32))))


# --- 7. deploy run: late cycles counted, --hz is the control rate, impossible rates refused ---

def test_a_late_wake_up_is_a_missed_deadline(robot_policy, monkeypatch):
    import dsact.experiments.realtime
    from dsact.experiments.realtime import run_realtime

    sleep, calls = time.sleep, []

    def late_every_third(s):  # the wake-ups of cycles 0, 3 and 6 come 8 ms late
        calls.append(s)
        sleep(s + (0.008 if len(calls) % 3 == 1 and len(calls) < 9 else 0.0))

    monkeypatch.setattr(dsact.experiments.realtime.time, "sleep", late_every_third)
    res = run_realtime(robot_policy, seconds=0.2)
    assert res["cycles"] == 10 and res["late_after_ms"] == 22.0
    # those three periods of 28 ms are late (a loaded machine may add late wake-ups of its
    # own); the schedule catches up after each
    assert res["missed_deadlines"] >= 3 and res["max_period_ms"] >= 27.0, res


def test_hz_sets_the_control_period_and_impossible_rates_are_refused(robot_policy, capsys):
    from dsact.experiments.realtime import run_realtime

    res = run_realtime(robot_policy, hz=10.0, seconds=0.5)
    assert res["cycles"] == 5 and res["drive_s"] == 0.5 and res["period_ms"] == 100.0
    assert res["max_period_ms"] >= 99.0  # simulated time is wall time: 100 ms a cycle
    assert res["trained_hz"] == 50.0
    _refused(capsys, ["deploy", "run", str(robot_policy), "--hz", "1e9"], "--hz must be between")
    for hz in ("0", "-5", "nan"):
        _refused(capsys, ["deploy", "run", str(robot_policy), "--hz", hz], "--hz", "positive")


# --- 8, 9. outputs checked before the work; bad paths, files and policies are one line --------

def test_robot_eval_checks_its_output_before_any_scenario(robot_policy, tmp_path, capsys,
                                                         monkeypatch):
    import dsact.experiments.robot as robot
    monkeypatch.setattr(robot, "evaluate", lambda *a, **k: pytest.fail("scenarios ran"))
    _refused(capsys, ["robot", "eval", str(robot_policy), "--out", "/nonexistent/x.json"],
             "/nonexistent", "does not exist")
    _refused(capsys, ["robot", "eval", str(robot_policy), "--out", str(tmp_path)],
             "is a directory")
    _refused(capsys, ["robot", "eval", "--controller", "classical", "--out", "/nonexistent/x.json"],
             "does not exist")


def test_bad_robot_paths_are_one_line(robot_policy, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("[[0, 0], [1,")
    one = tmp_path / "one.json"
    one.write_text("[[0, 0]]")
    same = tmp_path / "same.json"
    same.write_text("[[1, 1], [1, 1]]")
    for path, needle in (("zigzag", "unknown path 'zigzag'"), (str(bad), "bad.json"),
                         (str(one), "at least 2"), (str(same), "2 distinct")):
        for cmd in (["robot", "eval", "--controller", "classical", "--scenarios", "1"],
                    ["robot", "figures", "--controller", "classical", "--out", str(tmp_path / "f")],
                    ["deploy", "run", str(robot_policy)]):
            _refused(capsys, cmd + ["--path", path], needle)
    assert not (tmp_path / "f").exists()


def test_robot_commands_refuse_a_policy_of_another_env(point_run, capsys, tmp_path):
    for cmd in (["robot", "eval", str(point_run), "--scenarios", "1"],
                ["robot", "figures", str(point_run), "--out", str(tmp_path / "f")],
                ["deploy", "run", str(point_run)]):
        _refused(capsys, cmd, "dsact-test/Point-v0", "MobileRobot-v0")
    assert not (tmp_path / "f").exists()


def test_truncated_files_are_one_line_everywhere(robot_policy, tmp_path, capsys):
    from dsact.policy.export import export_npz
    from dsact.policy.jax_policy import Policy

    npz = export_npz(Policy.load(robot_policy), tmp_path / "r.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    for cmd in (["robot", "eval", str(cut), "--scenarios", "1"], ["deploy", "run", str(cut)],
                ["robot", "figures", str(cut), "--out", str(tmp_path / "f")],
                ["deploy", "bench", str(cut)], ["eval", str(cut)], ["export", str(cut),
                                                                    "--format", "onnx"]):
        line = _refused(capsys, cmd, "cut.npz", "not a readable dsact npz policy")
        assert "pickle" not in line
    msg = tmp_path / "cut.msgpack"
    msg.write_bytes(robot_policy.read_bytes()[:100])
    for cmd in (["robot", "eval", str(msg), "--scenarios", "1"], ["deploy", "run", str(msg)]):
        _refused(capsys, cmd, "cut.msgpack")


def test_eval_checks_the_video_file_before_rendering(point_run, capsys, monkeypatch):
    import dsact.evaluate
    monkeypatch.setattr(dsact.evaluate.Evaluator, "run", lambda *a, **k: pytest.fail("rendered"))
    _refused(capsys, ["eval", str(point_run), "--render-video", "/nonexistent/x.gif"],
             "does not exist")
    _refused(capsys, ["eval", str(point_run), "--render-video", "/tmp/x.mp4"], ".gif")
    _refused(capsys, ["eval", str(point_run), "--video-steps", "10"], "--video-steps needs --render-video")


def test_export_to_an_unwritable_place_is_one_line(robot_policy, capsys):
    _refused(capsys, ["export", str(robot_policy), "--out", "/proc/x.npz"], "cannot write")


def test_learn_takes_a_list_of_callbacks(tmp_path):
    seen = []
    model = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", **TINY)
    model.learn(iterations=20, callback=[lambda info: seen.append(info["iteration"]),
                                         lambda info: info["iteration"] < 4])
    assert seen == [1, 2, 3, 4]  # both called; the second stopped the run at 4
    with pytest.raises(ConfigError, match="callback must be"):
        model.learn(iterations=1, callback=[print, 3])
    model.close()


# --- 10. suite report only on sweeps ---------------------------------------------------------

def test_suite_report_refuses_a_folder_of_ordinary_runs(point_run, capsys):
    _refused(capsys, ["suite", "report", str(point_run.parent)], "not a sweep directory")
    assert not (point_run.parent / "report").exists()


# --- 11. an unreachable Ray head fails fast ------------------------------------------------------

def test_an_unreachable_ray_address_fails_in_seconds(tmp_path, capsys):
    pytest.importorskip("ray")
    t = time.perf_counter()
    _refused(capsys, ["train", "--sampler", "ray", "--ray-address", "127.0.0.1:1",
                      "--iterations", "2", *TINY_FLAGS, "--out", str(tmp_path)],
             "cannot reach a Ray cluster at 127.0.0.1:1")
    assert time.perf_counter() - t < 30
    from dsact.sampling.ray_samplers import check_reachable
    with pytest.raises(ConfigError, match="host:port"):
        check_reachable("nonsense")


# --- 12. an env that emits NaN: one line, and the same command can run again ----------------

class NaNPointEnv(PointEnv):
    def _obs(self):
        return np.array([np.nan if self.t >= 30 else self.x, 0.0], np.float32)


gym.register("dsact-test/NaNPoint-v0", entry_point=NaNPointEnv)


def test_a_nan_env_leaves_no_half_run_behind(tmp_path, capsys):
    argv = ["train", "--env", "dsact-test/NaNPoint-v0", "--iterations", "50", *TINY_FLAGS,
            "--out", str(tmp_path), "--run-name", "r"]
    for _ in range(2):  # the second time gets the same message, not "already holds a run"
        _refused(capsys, argv, "non-finite observation")
        assert not (tmp_path / "r").exists()


def test_resume_says_what_is_missing(point_run, tmp_path, capsys):
    import shutil
    run = tmp_path / "run"
    shutil.copytree(point_run, run)
    shutil.rmtree(run / "checkpoints")
    _refused(capsys, ["train", "--resume", str(run)], "no checkpoint to resume from",
             "--overwrite")
    line = _refused(capsys, ["train", "--env", "dsact-test/Point-v0", *TINY_FLAGS, "--out",
                             str(tmp_path), "--run-name", "run"], "already holds a run")
    assert "--resume" not in line  # nothing to resume from: only --overwrite is offered
    (run / "config.json").unlink()
    _refused(capsys, ["train", "--resume", str(run)], "not a run directory")


# --- 13. Ray sampler counts: a suggestion that works, num_envs following num_samplers -------

def test_sampler_count_suggestions_work():
    with pytest.raises(ConfigError) as err:
        build_config(sampler="ray", num_samplers=3, num_envs=2)
    fix = re.search(r"try (--num-envs \d+ --samples-per-iteration \d+)", str(err.value)).group(1)
    flags = dict(zip(fix.split()[::2], map(int, fix.split()[1::2])))
    cfg = build_config(sampler="ray", num_samplers=3, num_envs=flags["--num-envs"],
                       samples_per_iteration=flags["--samples-per-iteration"])
    assert cfg.run.num_envs == 3 and cfg.run.samples_per_iteration == 21
    with pytest.raises(ConfigError, match="try --num-envs 2$"):
        build_config(sampler="ray", num_samplers=2, num_envs=3)
    build_config(sampler="ray", num_samplers=2, num_envs=2)
    assert build_config(sampler="ray", num_samplers=4).run.num_envs == 4
    assert build_config(sampler="ray", num_samplers=4, num_envs=8,
                        samples_per_iteration=16).run.num_envs == 8


# --- 14. every command that plays a policy takes the same kinds of file -------------------

def test_eval_and_deploy_bench_take_policy_files_and_npz(point_run, tmp_path, capsys):
    assert main(["export", str(point_run), "--out", str(tmp_path / "p.npz")]) == 0
    results = []
    for source in (point_run, point_run / "policy_final.msgpack", tmp_path / "p.npz"):
        capsys.readouterr()
        assert main(["eval", str(source), "--episodes", "2", "--json"]) == 0
        results.append(json.loads(capsys.readouterr().out))
    assert len({r["env_id"] for r in results}) == 1
    # the numpy runtime acts as the JAX policy to float rounding: the same returns to 1e-3
    np.testing.assert_allclose(results[2]["returns"], results[0]["returns"], atol=1e-3)
    assert results[1]["returns"] == results[0]["returns"]
    assert main(["deploy", "bench", str(tmp_path / "p.npz"), "--calls", "1000", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["env_id"] == "dsact-test/Point-v0" and res["numpy_p99_ms"] > 0
    assert main(["export", str(tmp_path / "p.npz"), "--out", str(tmp_path / "p.onnx")]) == 0


def test_eval_of_a_policy_file_that_is_no_run_directory(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    _refused(capsys, ["eval", str(tmp_path / "empty")], "not a run directory")
    _refused(capsys, ["eval", str(tmp_path / "nothing.msgpack")], "does not exist")


# --- 15. messages that say what happened --------------------------------------------------

def test_the_eval_limit_note_names_its_cause(tmp_path, capsys):
    model = DSACT("Pendulum-v1", run_dir=tmp_path / "run", eval_max_steps=50, **TINY)
    model.learn(iterations=5)
    model.close()
    err = capsys.readouterr().err
    assert "50 steps; set by --eval-max-steps" in err and "no time limit of its own" not in err


def test_the_video_frame_count_is_the_gifs(point_run, tmp_path, capsys):
    from PIL import Image
    gym.register("dsact-test/RenderPoint-v0", entry_point=_RenderPoint, max_episode_steps=None)
    import shutil
    run = tmp_path / "run"
    shutil.copytree(point_run, run)
    for name in ("policy_final.msgpack",):
        from dsact.runs.serialization import load_arrays, save_arrays
        arrays, meta = load_arrays(run / name)
        meta["env"]["env_id"] = "dsact-test/RenderPoint-v0"
        save_arrays(run / name, arrays, meta)
    assert main(["eval", str(run), "--episodes", "1", "--render-video", str(tmp_path / "v.gif")]) == 0
    out = capsys.readouterr().out
    frames = int(re.search(r"\((\d+) frames\)", out).group(1))
    # 40 steps, every second one drawn; the GIF merges identical neighbours, and the count is the file's
    assert frames == Image.open(tmp_path / "v.gif").n_frames and 1 < frames <= 20


class _RenderPoint(PointEnv):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode=None):
        super().__init__()
        self.render_mode = render_mode

    def render(self):
        img = np.zeros((8, 8, 3), np.uint8)
        img[:, int(np.clip((self.x + 2) * 2, 0, 7))] = 255
        return img


def test_eval_of_an_envpool_run_says_it_plays_gymnasium(tmp_path, capsys):
    import jax

    from dsact import registry
    from dsact.envs import EnvSpec
    from dsact.policy.jax_policy import Policy

    cfg = build_config(env_id="Pendulum-v1", env_backend="envpool", hidden_sizes=(8,))
    spec = EnvSpec("Pendulum-v1", (3,), "float32", (-2.0,), (2.0,))
    algo = registry.make_algorithm("dsac-t", cfg.algo, 3, np.array([-2.0]), np.array([2.0]))
    Policy(algo, algo.init(jax.random.PRNGKey(0)).actor, spec,
           {"config": cfg.to_dict(), "env": spec.to_dict()}).save(tmp_path / "p.msgpack")
    assert main(["eval", str(tmp_path / "p.msgpack"), "--episodes", "1"]) == 0
    err = capsys.readouterr().err
    assert "note" in err and "envpool" in err and "gymnasium" in err


# --- 16. the sweep's dry run validates what the real one would refuse ---------------------

def test_suite_dry_run_validates_train_args_and_jobs(tmp_path, capsys):
    base = ["suite", "run", "benchmark", "--tasks", "Hopper", "--algos", "td3", "--seeds", "1",
            "--out", str(tmp_path / "s"), "--dry-run"]
    _refused(capsys, base + ["--train-args", "--xi 5"], "td3 does not read --xi")
    _refused(capsys, base + ["--jobs", "0"], "--jobs must be positive")
    _refused(capsys, base + ["--train-args", "--bogus 1"], "unrecognized arguments")
    assert main(base) == 0 and not (tmp_path / "s").exists()


# --- 17. an env module that is not importable -------------------------------------------------

def test_a_module_env_id_that_cannot_be_imported_says_pythonpath(tmp_path, capsys):
    _refused(capsys, ["train", "--env", "mymodule_not_here:Point-v0", "--out", str(tmp_path)],
             "mymodule_not_here", "PYTHONPATH")
