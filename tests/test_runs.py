"""Run directories that cannot be clobbered, and the rough edges of a first hour.

Each test reproduces one reported case; each failed before the fix."""

import json
import os
import signal
import stat
import subprocess
import sys
import time

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import DSACT, load_policy
from dsact.runs.checkpoint import list_checkpoints
from dsact.cli import main
from dsact.config import ConfigError, build_config
from dsact.envs import EnvError, with_action_bounds
from dsact.evaluate import DEFAULT_MAX_STEPS, Evaluator
from dsact.runs.serialization import load_arrays, read_meta
from dsact.training import PlainProgress, Trainer, TrainingDivergedError

from conftest import PointEnv, UnboundedEnv

TINY = ["--hidden-sizes", "32", "32", "--batch-size", "32", "--warmup", "200",
        "--eval-every", "10", "--eval-episodes", "2", "--no-tensorboard", "--no-progress"]


def _cli(*args, timeout=240, **kw):
    return subprocess.run([sys.executable, "-m", "dsact", *args], capture_output=True,
                          text=True, timeout=timeout, cwd="/tmp", **kw)


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("dsact: error:"), lines[0]
    return lines[0]


def _snapshot(run):
    return {p.relative_to(run).as_posix(): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name != ".lock"}


# --- 1. one run per directory at a time --------------------------------------------------------

def test_second_run_into_a_locked_directory_is_refused(tmp_path, tiny_hparams):
    first = Trainer(build_config(iterations=10, **tiny_hparams), tmp_path / "dup")
    try:
        with pytest.raises(ConfigError, match="in use by another training run"):
            Trainer(build_config(iterations=10, seed=2, **tiny_hparams), tmp_path / "dup")
        # another process is refused by the same OS lock, with one line and exit 2
        p = _cli("train", "--out", str(tmp_path), "--run-name", "dup", "--iterations", "10",
                 "--seed", "2", *TINY)
        assert p.returncode == 2
        assert "in use by another training run" in _one_error_line(p.stderr)
        assert "training" not in p.stdout
    finally:
        first.close()
    # released on close: now the directory is refused only because it holds a run
    with pytest.raises(ConfigError, match="already holds a run"):
        Trainer(build_config(iterations=10, **tiny_hparams), tmp_path / "dup")


def test_lock_is_released_when_the_process_is_killed(tmp_path):
    code = ("import time\nfrom dsact.runs.rundir import claim\n"
            "lock = claim(%r)\nprint('locked', flush=True)\ntime.sleep(60)\n"
            % str(tmp_path / "run"))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        from dsact.runs.rundir import claim
        with pytest.raises(ConfigError, match="in use"):
            claim(tmp_path / "run")
        proc.kill()
        proc.wait(30)
        claim(tmp_path / "run").release()  # the kernel dropped the dead process's lock
    finally:
        proc.kill()


# --- 2. an existing run directory is never overwritten silently ---------------------------------

@pytest.mark.slow
def test_training_into_a_finished_run_is_refused_and_changes_nothing(tmp_path):
    args = ["train", "--out", str(tmp_path), "--run-name", "r", "--checkpoint-every", "10", *TINY]
    assert _cli(*args, "--iterations", "30").returncode == 0
    before = _snapshot(tmp_path / "r")
    p = _cli(*args, "--iterations", "10", "--seed", "3")
    assert p.returncode == 2
    line = _one_error_line(p.stderr)
    assert "already holds a run" in line and "--resume" in line and "--overwrite" in line
    assert _snapshot(tmp_path / "r") == before


@pytest.mark.slow
def test_overwrite_replaces_the_old_run_entirely(tmp_path):
    args = ["train", "--out", str(tmp_path), "--run-name", "r", "--checkpoint-every", "10", *TINY]
    assert _cli(*args, "--iterations", "30").returncode == 0
    p = _cli(*args, "--iterations", "10", "--seed", "3", "--overwrite")
    assert p.returncode == 0, p.stderr
    run = tmp_path / "r"
    # only the new run's checkpoint: the old, higher-numbered ones cannot outrank it
    assert [c.name for c in list_checkpoints(run)] == ["ckpt_000000010.msgpack"]
    rows = (run / "progress.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("10,")
    assert json.loads((run / "config.json").read_text())["run"]["seed"] == 3
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(".")) == [".lock"]


def test_learn_after_load_continues_in_a_new_directory_and_keeps_the_old(tmp_path, tiny_hparams):
    model = DSACT("Pendulum-v1", out=str(tmp_path), run_name="orig", **tiny_hparams)
    model.learn(iterations=20)
    model.save(tmp_path / "m.dsact")
    model.close()
    before = _snapshot(tmp_path / "orig")
    again = DSACT.load(tmp_path / "m.dsact")
    again.learn(iterations=10)
    again.close()
    assert again.run_dir != tmp_path / "orig" and again.run_dir.parent == tmp_path
    assert _snapshot(tmp_path / "orig") == before
    assert [r["iteration"] for r in again.history] == [30]
    # a run_name pointing at the old run is refused, not truncated
    with pytest.raises(ConfigError, match="already holds a run"):
        DSACT.load(tmp_path / "m.dsact", run_name="orig").learn(iterations=5)
    assert _snapshot(tmp_path / "orig") == before


# --- 3. default names ----------------------------------------------------------------------------

def test_default_run_names_are_unique(tmp_path):
    a = DSACT("Pendulum-v1", critic_lr=1e-3, out=str(tmp_path)).run_dir
    b = DSACT("Pendulum-v1", critic_lr=1e-5, out=str(tmp_path)).run_dir
    assert a != b and a.parent == b.parent == tmp_path
    assert not a.exists() and not b.exists()  # names are reserved without creating anything


# --- 4. resume to a smaller total ---------------------------------------------------------------

@pytest.mark.slow
def test_resume_to_fewer_iterations_than_done_is_refused(tmp_path):
    args = ["train", "--out", str(tmp_path), "--run-name", "r", "--checkpoint-every", "10", *TINY]
    assert _cli(*args, "--iterations", "20").returncode == 0
    before = _snapshot(tmp_path / "r")
    p = _cli("train", "--resume", str(tmp_path / "r"), "--iterations", "10")
    assert p.returncode == 2
    assert "at iteration 20" in _one_error_line(p.stderr)
    assert _snapshot(tmp_path / "r") == before


# --- 5. the divergence guard judges what the update uses ----------------------------------------

def test_guard_ignores_a_non_finite_diagnostic_but_not_a_used_metric(tmp_path, tiny_hparams):
    t = Trainer(build_config(iterations=10, **tiny_hparams), tmp_path / "run")
    try:
        good = {"critic_loss": np.float32(np.inf), "td_error": np.float32(1.0)}
        # the NLL diagnostic alone never stops a run
        assert t.guard.check(t.state, [good, good], t.iteration)["td_error"] == 1.0
        with pytest.raises(TrainingDivergedError, match="non-finite td_error"):
            t.guard.check(t.state, [good, {**good, "td_error": np.float32(np.nan)}], t.iteration)
        # one non-finite weight anywhere in the state stops it too; integer leaves are not judged
        bad = t.state._replace(critic_target=jax.tree_util.tree_map(
            lambda x: x.at[(0,) * x.ndim].set(np.inf), t.state.critic_target))
        with pytest.raises(TrainingDivergedError, match="non-finite parameters"):
            t.guard.check(bad, [good], t.iteration)
        with pytest.raises(TrainingDivergedError, match="non-finite parameters"):
            t.guard.require_finite(t.state._replace(log_alpha=jnp.float32(np.nan)), t.iteration)
        t.guard.require_finite(t.state._replace(step=jnp.int32(-1)), t.iteration)
    finally:
        t.close()


def test_logged_nll_carries_epsilon_and_sigma_min_is_logged(tmp_path, tiny_hparams):
    from dsact.algos.dsac import gaussian_nll
    y, q = np.array([1.0, 2.0], np.float32), np.array([0.5, 2.5], np.float32)
    tiny = np.array([1e-30, 1e-30], np.float32)
    assert np.isfinite(gaussian_nll(y, q, tiny, 0.1))
    sigma = np.array([2.0, 3.0], np.float32)
    exact = np.mean(0.5 * (y - q) ** 2 / (sigma**2 + 0.1) + 0.5 * np.log(sigma**2 + 0.1))
    assert float(gaussian_nll(y, q, sigma, 0.1)) == pytest.approx(exact, rel=1e-6)
    t = Trainer(build_config(iterations=10, **tiny_hparams), tmp_path / "run")
    try:
        t.run(10)
        row = t.history[-1]
        for i in (1, 2):
            assert 0 < row[f"sigma_min_{i}"] <= row[f"sigma_mean_{i}"]
    finally:
        t.close()


# --- 6. continuing after load() ------------------------------------------------------------------

@pytest.mark.slow
def test_continue_after_load_at_an_odd_iteration_keeps_counters_and_phase(tmp_path, tiny_hparams):
    hp = dict(tiny_hparams, eval_every=4)
    straight = DSACT("Pendulum-v1", out=str(tmp_path), **hp)
    straight.learn(iterations=12)
    s_state = straight._trainer.state
    straight.close()

    first = DSACT("Pendulum-v1", out=str(tmp_path), **hp)
    first.learn(iterations=5)  # odd: the next update is an odd one, without the actor step
    first.save(tmp_path / "m.dsact")
    env_steps_at_save = first._trainer.env_steps
    first.close()
    cont = DSACT.load(tmp_path / "m.dsact", out=str(tmp_path))
    cont.learn(iterations=7)
    c = cont._trainer
    cont.close()
    assert c.iteration == 12 and [r["iteration"] for r in cont.history] == [8, 12]
    assert int(c.state.step) == int(s_state.step) == 12
    # the actor stepped on the same parity as in the straight run (6 of 12 updates)
    assert int(c.state.actor_steps) == int(s_state.actor_steps) == 6
    # no new uniform warm-up: one minibatch from the loaded policy, then 20 per iteration
    assert c.env_steps == env_steps_at_save + hp["batch_size"] + 7 * 20


def test_random_warmup_after_load_on_request(tmp_path, tiny_hparams):
    m = DSACT("Pendulum-v1", out=str(tmp_path), **tiny_hparams)
    m.learn(iterations=4)
    m.save(tmp_path / "m.dsact")
    steps = m._trainer.env_steps
    m.close()
    again = DSACT.load(tmp_path / "m.dsact", random_warmup=True)
    again.learn(iterations=1)
    assert again._trainer.env_steps == steps + tiny_hparams["warmup"] + 20
    again.close()


# --- 7. divergence is reported as divergence -----------------------------------------------------

@pytest.mark.slow
def test_divergence_from_huge_rates_is_exit_1_and_names_a_good_checkpoint(tmp_path):
    p = _cli("train", "--env", "Pendulum-v1", "--out", str(tmp_path), "--run-name", "d",
             "--iterations", "300", "--reward-scale", "1e6", "--critic-lr", "100",
             "--actor-lr", "100", "--alpha-lr", "100", "--checkpoint-every", "1",
             "--keep-checkpoints", "50", *TINY)
    assert p.returncode == 1, p.stderr
    line = _one_error_line(p.stderr)
    assert "diverged" in line and "env returned" not in line
    named = line.split("the last good checkpoint is ")[1].split(",")[0]
    assert named == str(list_checkpoints(tmp_path / "d")[-1])
    arrays, _ = load_arrays(named)
    assert all(np.all(np.isfinite(a)) for k, a in arrays.items()
               if k.startswith("state/") and a.dtype.kind == "f")


# --- 8. seeds -------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", ["-1", "99999999999999999999", "4294967296"])
def test_bad_seeds_are_one_line_errors(seed, tmp_path, capsys):
    assert main(["train", "--seed", seed, "--out", str(tmp_path)]) == 2
    assert "seed must be an integer from 0 to 4294967295" in _one_error_line(capsys.readouterr().err)
    run = tmp_path / "run"
    run.mkdir()
    assert main(["eval", str(run), "--seed", seed]) == 2
    assert "--seed must be an integer" in _one_error_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == [run]


# --- 9. unbounded action spaces -------------------------------------------------------------------

def test_the_advice_for_an_unbounded_action_space_works(tmp_path, tiny_hparams):
    with pytest.raises(EnvError, match="with_action_bounds") as exc:
        DSACT(UnboundedEnv(), eval_env=UnboundedEnv(), out=str(tmp_path), **tiny_hparams).learn(iterations=1)
    assert "ClipAction" not in str(exc.value)
    env = with_action_bounds(UnboundedEnv(), -1.0, 1.0)
    assert np.all(np.isfinite(env.action_space.low)) and np.all(np.isfinite(env.action_space.high))
    assert np.asarray(env.step(np.array([5.0], np.float32))[0]).shape == (2,)  # clipped, accepted
    model = DSACT(with_action_bounds(UnboundedEnv(), -1.0, 1.0),
                  eval_env=with_action_bounds(UnboundedEnv(), -1.0, 1.0), out=str(tmp_path),
                  **tiny_hparams)
    model.learn(iterations=10)
    model.close()
    assert model.history[-1]["iteration"] == 10


# --- 10. clear errors from the API ----------------------------------------------------------------

class WrongShapeEnv(PointEnv):
    def step(self, action):
        obs, *rest = super().step(action)
        return np.concatenate([obs, obs]), *rest


def test_api_errors_are_clear(tmp_path, tiny_hparams):
    vec = gym.make_vec("Pendulum-v1", num_envs=2)
    with pytest.raises(ConfigError, match="num_envs"):
        DSACT(vec)
    vec.close()
    with pytest.raises(EnvError, match=r"observation of shape \(4,\).*declares \(2,\)"):
        DSACT(WrongShapeEnv(), eval_env=PointEnv(), out=str(tmp_path), **tiny_hparams).learn(iterations=5)

    model = DSACT("Pendulum-v1", out=str(tmp_path), **tiny_hparams)
    model.learn(iterations=np.int64(10))  # numpy integers count as integers
    with pytest.raises(ConfigError, match="it is a directory"):
        model.save(tmp_path)
    with pytest.raises(ConfigError, match="does not exist"):
        model.save(tmp_path / "no" / "such" / "m.dsact")
    model.save(tmp_path / "m.dsact")
    model.close()
    with pytest.raises(ConfigError, match=r"trained on Pendulum-v1 \(observations \(3,\)"):
        DSACT.load(tmp_path / "m.dsact", env="MountainCarContinuous-v0")
    with pytest.raises(ConfigError, match="trained on Pendulum-v1"):
        DSACT.load(tmp_path / "m.dsact", env=PointEnv())

    act, _ = load_policy(model.run_dir / "policy_final.msgpack")
    assert act(np.zeros(3)).shape == (1,) and act(np.zeros((4, 3))).shape == (4, 1)
    with pytest.raises(ValueError, match=r"shape \(5,\); this policy \(Pendulum-v1\) expects \(3,\)"):
        act(np.zeros(5))
    with pytest.raises(ValueError, match="expects"):
        model.predict(np.zeros((2, 7)))


# --- 11. evaluation of an env without a time limit -------------------------------------------------

class EndlessEnv(PointEnv):
    def step(self, action):
        obs, reward, _, _, info = super().step(action)
        return obs, reward, False, False, info


def test_evaluation_of_an_endless_env_stops_at_the_limit(tmp_path, tiny_hparams, capsys):
    ev = Evaluator([EndlessEnv, EndlessEnv], 2, 0, "endless")
    returns = ev.run(lambda obs: np.zeros((len(obs), 1), np.float32))
    assert ev.max_steps == DEFAULT_MAX_STEPS and ev.cut_episodes == 2 and returns.shape == (2,)
    ev = Evaluator([EndlessEnv], 1, 0, "endless", max_steps=25)
    ev.run(lambda obs: np.zeros((len(obs), 1), np.float32))
    assert ev.cut_episodes == 1
    assert Evaluator([lambda: gym.make("Pendulum-v1")], 1, 0, "p").max_steps == 200  # its own

    model = DSACT(EndlessEnv(), eval_env=EndlessEnv(), out=str(tmp_path), eval_max_steps=50,
                  **tiny_hparams)
    model.learn(iterations=10)
    model.close()
    assert "reached the evaluation step limit (50 steps; set by --eval-max-steps)" in capsys.readouterr().err


# --- 12. what a user sees ----------------------------------------------------------------------------

@pytest.mark.slow
def test_version_and_preset_aware_help():
    from dsact import __version__
    p = _cli("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"dsact {__version__}"
    p = _cli("train", "--help", env={**os.environ, "COLUMNS": "400"})
    help_ = " ".join(p.stdout.split())
    assert "--algo dsacv1, dsac-t-no-twin, ddpg: False" in help_
    assert "--algo ppo, trpo: 2000" in help_
    assert "{" not in help_.split("--protocol")[1].split("--")[0]  # no raw dict


# --- 13. progress output in a log --------------------------------------------------------------------

@pytest.mark.slow
def test_progress_in_a_redirected_log_has_no_carriage_returns(tmp_path):
    args = [a for a in TINY if a != "--no-progress"]
    p = _cli("train", "--out", str(tmp_path), "--run-name", "r", "--iterations", "20", *args)
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr and "\r" not in p.stdout


def test_plain_progress_prints_lines(capsys):
    bar = PlainProgress(total=10, desc="dsac-t Pendulum-v1")
    bar.every_s = 0.0
    bar.set_postfix(eval_return="-150.0")
    bar.update(5)
    err = capsys.readouterr().err
    assert "iteration 5/10 (50%)" in err and "eval return -150.0" in err and "\r" not in err


# --- 14. signals ---------------------------------------------------------------------------------------

def test_sigint_during_a_long_warmup_stops_promptly_with_a_checkpoint(tmp_path):
    args = ["train", "--out", str(tmp_path), "--run-name", "w", "--iterations", "50",
            "--warmup", "200000", "--hidden-sizes", "32", "32", "--no-tensorboard",
            "--no-progress", "--eval-episodes", "2"]
    proc = subprocess.Popen([sys.executable, "-m", "dsact", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd="/tmp")
    assert proc.stdout.readline().startswith("dsact: training")
    # Soon after the banner: the set-up before the warm-up (tracing the update step for the
    # log's columns) took 1.3 s on a 2.0 GHz Xeon, and a signal during it gets a checkpoint too.
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    ckpts = list_checkpoints(tmp_path / "w")
    assert [c.name for c in ckpts] == ["ckpt_000000000.msgpack"]
    assert read_meta(ckpts[0])["iteration"] == 0
    stored = int(load_arrays(ckpts[0])[0]["buffer/total_added"])
    assert 0 < stored < 200_000  # stopped inside the warm-up, not after it


def test_a_second_signal_aborts_at_once(tmp_path, tiny_hparams):
    t = Trainer(build_config(iterations=10, **tiny_hparams), tmp_path / "run")
    try:
        t.signals.install()
        os.kill(os.getpid(), signal.SIGINT)
        assert t.signals.received == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
    finally:
        t.signals.restore()
        t.close()


# --- 15. failed starts leave nothing -------------------------------------------------------------------

@pytest.mark.parametrize("args", [
    ["--env", "NoSuchEnv-v9"], ["--env", "CartPole-v1", "--algo", "td3"], ["--seed", "-1"],
    ["--env", "dsact-test/Unbounded-v0"]])
def test_failed_start_creates_no_run_directory(args, tmp_path, capsys):
    assert main(["train", *args, "--out", str(tmp_path / "out"), "--run-name", "r"]) == 2
    out = capsys.readouterr().out
    assert "training" not in out
    assert not (tmp_path / "out" / "r").exists()


# --- 16. file formats and modes -------------------------------------------------------------------------

def test_progress_csv_uses_lf_and_files_follow_the_umask(tmp_path, tiny_hparams):
    old = os.umask(0o027)
    try:
        t = Trainer(build_config(iterations=10, checkpoint_every=10, **tiny_hparams), tmp_path / "r")
        t.run(10)
        t.close()
    finally:
        os.umask(old)
    run = tmp_path / "r"
    assert b"\r" not in (run / "progress.csv").read_bytes()
    for name in ("config.json", "policy_final.msgpack", "progress.csv",
                 f"checkpoints/{list_checkpoints(run)[-1].name}"):
        assert stat.S_IMODE((run / name).stat().st_mode) == 0o640, name


@pytest.mark.slow
def test_sigterm_during_training_checkpoints_exits_130_and_resumes(tmp_path):
    args = ["train", "--out", str(tmp_path), "--run-name", "t", "--iterations", "100000",
            "--checkpoint-every", "0", *TINY]
    proc = subprocess.Popen([sys.executable, "-m", "dsact", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd="/tmp")
    assert proc.stdout.readline().startswith("dsact: training")
    assert proc.stdout.readline().startswith("iteration")  # the first evaluation: training runs
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGTERM" in err and "--resume" in err
    ckpts = list_checkpoints(tmp_path / "t")
    assert len(ckpts) == 1
    stopped_at = read_meta(ckpts[0])["iteration"]
    assert 10 <= stopped_at < 100000
    p = _cli("train", "--resume", str(tmp_path / "t"), "--iterations", str(stopped_at + 10))
    assert p.returncode == 0, p.stderr
    rows = (tmp_path / "t" / "progress.csv").read_text().splitlines()[1:]
    assert int(rows[-1].split(",")[0]) == stopped_at + 10
