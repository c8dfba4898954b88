"""Checkpoints: exact resume, crash in the middle of a write, unsafe or damaged files."""

import json
import os
import pickle
import signal
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT
from dsact.runs.checkpoint import list_checkpoints
from dsact.config import build_config
from dsact.errors import TrainingInterrupted
from dsact.runs.serialization import FileFormatError, load_arrays, read_meta
from dsact.training import Trainer, resume_run

from conftest import progress_rows

HP = dict(env_id="Pendulum-v1", seed=5, hidden_sizes=[32, 32], batch_size=32, warmup=200,
          eval_every=10, eval_episodes=2, checkpoint_every=10, progress=False, tensorboard=False)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    run = tmp_path_factory.mktemp("straight") / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    t.run(30)
    t.close()
    return progress_rows(run / "progress.csv")


def test_stop_and_resume_equals_straight_through(tmp_path, straight):
    run = tmp_path / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    t.run(30, callback=lambda info: info["iteration"] < 15)  # stop at 15; newest ckpt is 10
    t.close()
    assert [p.name for p in list_checkpoints(run)] == ["ckpt_000000010.msgpack"]
    resumed = resume_run(run)
    assert resumed.iteration == 10
    resumed.run(30)
    resumed.close()
    rows = progress_rows(run / "progress.csv")
    assert len(rows) == 3 and rows == straight
    assert len(list_checkpoints(run)) == 2  # keep_checkpoints=2: 20 and 30


def _stop_at(iteration: int):
    """A callback that sends this process SIGINT after ``iteration`` (a user's Ctrl-C)."""
    def callback(info):
        if info["iteration"] == iteration:
            os.kill(os.getpid(), signal.SIGINT)
        return True
    return callback


def test_ctrl_c_then_resume_equals_straight_through(tmp_path, straight):
    run = tmp_path / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    with pytest.raises(TrainingInterrupted):
        t.run(30, callback=_stop_at(15))  # between scheduled checkpoints, mid-episode
    t.close()
    ckpt = list_checkpoints(run)[-1]
    assert ckpt.name == "ckpt_000000016.msgpack" and read_meta(ckpt)["episodes"] == "kept"
    fork = DSACT.load(ckpt, run_dir=tmp_path / "fork")  # a new run from it trains alike
    fork.learn(iterations=14)
    fork.close()
    assert progress_rows(tmp_path / "fork") == straight[1:]
    resumed = resume_run(run)
    assert resumed.iteration == 16
    resumed.run(30)
    resumed.close()
    assert progress_rows(run / "progress.csv") == straight  # the rows after the stop too


def test_an_episode_begun_by_an_autoreset_is_replayed_from_its_own_start(tmp_path):
    hp = {**HP, "checkpoint_every": 0}  # no scheduled checkpoint restarts the episodes
    t = Trainer(build_config(iterations=20, **hp), tmp_path / "straight")
    t.run(20)
    t.close()
    t = Trainer(build_config(iterations=20, **hp), tmp_path / "run")
    with pytest.raises(TrainingInterrupted):
        t.run(20, callback=_stop_at(14))  # 200 + 15 x 20 env steps: the third episode
    t.close()
    begun = json.loads(read_meta(list_checkpoints(tmp_path / "run")[-1])["episode_state"])["begun"]
    assert "rng" in begun[0]  # begun by an autoreset: its generator's state, not a seed
    resumed = resume_run(tmp_path / "run")
    resumed.run(20)
    resumed.close()
    assert progress_rows(tmp_path / "run") == progress_rows(tmp_path / "straight")


@pytest.mark.parametrize("when", ["warm-up", "training"])
def test_ctrl_c_with_vector_envs_then_resume_equals_straight_through(when, tmp_path,
                                                                     monkeypatch):
    from dsact.training import offpolicy

    hp = {**HP, "env_id": "CartPole-v1", "num_envs": 2, "samples_per_iteration": 8,
          "warmup": 400}  # episodes end in the warm-up and after it, in both envs
    t = Trainer(build_config(iterations=20, **hp), tmp_path / "straight")
    t.run(20)
    t.close()
    monkeypatch.setattr(offpolicy, "_WARMUP_CHUNK", 50)
    t = Trainer(build_config(iterations=20, **hp), tmp_path / "run")
    collect = t.sampler.collect

    def collect_then_stop(*a, **k):  # the signal arrives during the warm-up's third chunk
        if t.sampler.env_steps == 200:
            t.signals.received = "SIGINT"
        return collect(*a, **k)
    if when == "warm-up":
        t.sampler.collect = collect_then_stop
        with pytest.raises(TrainingInterrupted):
            t.run(20)
        held = int(load_arrays(list_checkpoints(tmp_path / "run")[-1])[0]["buffer/total_added"])
        assert held == 300
    else:  # between rows: the returns of episodes finished since the last row carry over
        with pytest.raises(TrainingInterrupted):
            t.run(20, callback=_stop_at(13))
    t.close()
    resumed = resume_run(tmp_path / "run")
    resumed.run(20)
    resumed.close()
    assert progress_rows(tmp_path / "run") == progress_rows(tmp_path / "straight")


class _Drifting(gym.Env):
    """Pendulum-like, but each instance's dynamics differ: replaying it cannot arrive at the
    same state (the case an env that is not deterministic given seed and actions stands for)."""
    made = 0
    observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        _Drifting.made += 1
        self.drift = 0.01 * _Drifting.made

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.x, {}

    def step(self, action):
        self.x = np.clip(self.x + 0.1 * float(action[0]) + self.drift, -10, 10).astype(np.float32)
        return self.x, -float(self.x @ self.x), False, False, {}


gym.register("dsact-test/Drifting-v0", entry_point=_Drifting, max_episode_steps=1000)


def test_a_stopped_run_whose_env_cannot_be_replayed_restarts_and_says_so(tmp_path, capsys):
    hp = {**HP, "env_id": "dsact-test/Drifting-v0", "warmup": 100}
    t = Trainer(build_config(iterations=20, **hp), tmp_path / "run")
    with pytest.raises(TrainingInterrupted):
        t.run(20, callback=_stop_at(5))
    t.close()
    resumed = resume_run(tmp_path / "run")
    err = capsys.readouterr().err
    assert "replayed to another state" in err and "not bit-identically" in err
    assert resumed.sampler._ep_len.tolist() == [0]  # restarted, as after a scheduled checkpoint
    resumed.run(20)
    resumed.close()
    assert [int(r["iteration"]) for r in progress_rows(tmp_path / "run")] == [10, 20]


@pytest.mark.slow
def test_kill_during_checkpoint_write_then_resume(tmp_path, straight):
    run = tmp_path / "run"
    args = [sys.executable, "-m", "dsact", "train", "--out", str(tmp_path), "--run-name", "run",
            "--iterations", "30", "--no-progress", "--no-tensorboard"]
    for k, v in HP.items():
        if k in ("progress", "tensorboard"):
            continue
        flag = "--" + k.replace("_", "-")
        args += [flag, *map(str, v)] if isinstance(v, list) else [flag, str(v)]
    env = {**os.environ, "DSACT_TEST_KILL_IN_CHECKPOINT": "20"}
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 137, p.stderr
    assert [c.name for c in list_checkpoints(run)] == ["ckpt_000000010.msgpack"]
    assert any(f.name.endswith(".tmp") for f in (run / "checkpoints").iterdir())  # the torn write
    p = subprocess.run([sys.executable, "-m", "dsact", "train", "--resume", str(run)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "iteration 10" in p.stdout
    assert progress_rows(run / "progress.csv") == straight


def test_damaged_and_foreign_files_give_clear_errors(tmp_path):
    t = Trainer(build_config(iterations=10, **HP), tmp_path / "run")
    t.run(10)
    t.close()
    good = list_checkpoints(tmp_path / "run")[-1]
    data = good.read_bytes()
    cases = {
        "truncated": data[: len(data) // 2],
        "bitflip": data[:-100] + bytes([data[-100] ^ 0x01]) + data[-99:],
        "json": b'{"format": "dsact"}',
        "empty": b"",
    }
    for name, blob in cases.items():
        bad = tmp_path / f"{name}.msgpack"
        bad.write_bytes(blob)
        with pytest.raises(FileFormatError) as e:
            load_arrays(bad)
        assert str(bad) in str(e.value)


class _Boom:
    def __reduce__(self):
        return (os.system, ("touch PWNED_BY_PICKLE",))


def _checkpoint_at_10(run):
    """The checkpoint at iteration 10 of a 10-iteration run of HP in ``run``."""
    t = Trainer(build_config(iterations=10, **HP), run)
    t.run(10)
    t.close()
    return list_checkpoints(run)[-1]


@pytest.mark.slow
def test_pickle_payload_does_not_execute(tmp_path, monkeypatch):
    run = tmp_path / "run"
    ckpt = _checkpoint_at_10(run)
    ckpt.write_bytes(pickle.dumps(_Boom()))
    monkeypatch.chdir(tmp_path)  # where the payload would write; restored after the test
    with pytest.raises(FileFormatError, match="not a dsact file"):
        resume_run(run)
    assert not (tmp_path / "PWNED_BY_PICKLE").exists()
    p = subprocess.run([sys.executable, "-m", "dsact", "train", "--resume", str(run)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert not (tmp_path / "PWNED_BY_PICKLE").exists()


def test_nan_reward_is_caught_with_env_and_step(tmp_path):
    import gymnasium as gym

    from dsact.envs import EnvError

    class NanReward(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.n = 0

        def step(self, a):
            o, r, te, tr, i = self.env.step(a)
            self.n += 1
            return o, (float("nan") if self.n == 250 else r), te, tr, i

    env = NanReward(gym.make("Pendulum-v1"))
    m = DSACT(env, eval_env=gym.make("Pendulum-v1"), run_dir=tmp_path / "r", warmup=100,
              hidden_sizes=(16,), batch_size=16, eval_every=5, eval_episodes=1, progress=False,
              tensorboard=False)
    with pytest.raises(EnvError, match=r"non-finite reward at env step 250"):
        m.learn(iterations=20)


def test_nan_observation_is_caught_with_env_and_step(tmp_path):
    import gymnasium as gym

    from dsact.envs import EnvError

    class NanObs(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.n = 0

        def step(self, a):
            o, r, te, tr, i = self.env.step(a)
            self.n += 1
            return (o * np.nan if self.n == 130 else o), r, te, tr, i

    m = DSACT(NanObs(gym.make("Pendulum-v1")), eval_env=gym.make("Pendulum-v1"),
              run_dir=tmp_path / "r", warmup=100, hidden_sizes=(16,), batch_size=16,
              eval_every=5, eval_episodes=1, progress=False, tensorboard=False)
    with pytest.raises(EnvError, match=r"env 'Pendulum-v1' returned a non-finite observation at env step 130"):
        m.learn(iterations=20)


def test_divergence_stops_with_iteration_and_keeps_last_checkpoint(tmp_path):
    from dsact.training import TrainingDivergedError

    run = tmp_path / "run"
    # learning rates that blow up within a few dozen updates, checkpoints every iteration
    hp = {**HP, "checkpoint_every": 1, "keep_checkpoints": 1000, "eval_every": 1000}
    t = Trainer(build_config(iterations=400, reward_scale=1e6, critic_lr=100.0, actor_lr=100.0,
                             alpha_lr=100.0, **hp), run)
    with pytest.raises(TrainingDivergedError, match=r"diverged at iteration (\d+): ") as exc:
        t.run(400)
    t.close()
    ckpts = list_checkpoints(run)
    assert ckpts, "the run diverged before its first checkpoint: the test checks nothing"
    assert str(ckpts[-1]) in str(exc.value)  # the message names the last good checkpoint
    for ckpt in ckpts:  # every checkpoint written before is intact, loadable and finite
        arrays, _ = load_arrays(ckpt)
        assert all(np.all(np.isfinite(a)) for k, a in arrays.items()
                   if k.startswith("state/") and a.dtype.kind == "f")


def test_unwritable_output_directory_is_refused_before_training(tmp_path, capsys):
    from dsact.cli import main

    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    code = main(["train", "--out", str(blocker / "runs"), "--iterations", "5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not writable" in err[0]


def test_a_failed_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    import errno

    from dsact.runs import serialization
    from dsact.training import CheckpointWriteError

    run = tmp_path / "run"
    t = Trainer(build_config(iterations=20, **HP), run)  # checkpoints every 10 iterations
    real = serialization.save_arrays

    def disk_full(path, arrays, meta=None, **kw):
        if "ckpt_000000020" in str(path):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, arrays, meta, **kw)

    monkeypatch.setattr(serialization, "save_arrays", disk_full)
    with pytest.raises(CheckpointWriteError, match=r"iteration 20.*No space left on device.*"
                       r"ckpt_000000010\.msgpack is intact"):
        t.run(20)
    t.close()
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["ckpt_000000010.msgpack"]
    load_arrays(run / "checkpoints" / "ckpt_000000010.msgpack")  # still a valid file


def test_files_with_stacked_twin_critics_still_load():
    # Older files kept twin critics as one tree stacked on a leading axis (critic/0/w of
    # shape (2, in, out)); now a tuple of trees (critic/1/0/w). Old files load by slicing.
    from dsact.runs.serialization import unflatten_like
    r = np.random.default_rng(0)
    stacked = {"critic/0/w": r.normal(size=(2, 3, 4)).astype(np.float32),
               "critic/0/b": r.normal(size=(2, 4)).astype(np.float32)}
    template = {"critic": tuple([{"w": np.zeros((3, 4), np.float32),
                                  "b": np.zeros(4, np.float32)}] for _ in range(2))}
    out = unflatten_like(template, stacked, "", "old.dsact")
    for i in range(2):
        np.testing.assert_array_equal(out["critic"][i][0]["w"], stacked["critic/0/w"][i])
        np.testing.assert_array_equal(out["critic"][i][0]["b"], stacked["critic/0/b"][i])
    with pytest.raises(FileFormatError, match="missing array"):
        unflatten_like(template, {"critic/0/w": stacked["critic/0/w"]}, "", "old.dsact")


def test_a_shape_only_template_checks_every_array():
    # Policy.load and DSACT.load take their template from jax.eval_shape (no initial values
    # are computed just to be overwritten): shapes and dtypes are still checked per array
    import jax
    from dsact.runs.serialization import unflatten_like
    template = {"actor": [{"w": jax.ShapeDtypeStruct((3, 4), np.float32),
                           "b": jax.ShapeDtypeStruct((4,), np.float32)}],
                "step": jax.ShapeDtypeStruct((), np.int32)}
    good = {"actor/0/w": np.ones((3, 4), np.float32), "actor/0/b": np.ones(4, np.float32),
            "step": np.array(7, np.int32)}
    out = unflatten_like(template, good, "", "p.msgpack")
    assert int(out["step"]) == 7 and out["actor"][0]["w"].shape == (3, 4)
    with pytest.raises(FileFormatError, match=r"'actor/0/w' is float32\[4, 3\], expected"
                                              r" float32\[3, 4\]"):
        unflatten_like(template, {**good, "actor/0/w": np.ones((4, 3), np.float32)}, "", "p")
    with pytest.raises(FileFormatError, match=r"'step' is float32\[\], expected int32\[\]"):
        unflatten_like(template, {**good, "step": np.array(7, np.float32)}, "", "p")


def test_a_checkpoint_loads_as_the_policy_the_run_had_then(tmp_path, tiny_hparams):
    from dsact import load_policy
    from dsact.policy.export import load_any

    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run", obs_norm=True,
              **{**tiny_hparams, "checkpoint_every": 6, "keep_checkpoints": 5})
    m.learn(iterations=12)
    m.close()
    first, last = list_checkpoints(tmp_path / "run")
    obs = np.random.default_rng(1).uniform(-1, 1, (20, 2)).astype(np.float32)
    final, _ = load_policy(tmp_path / "run" / "policy_final.msgpack")
    from_last = load_any(last)
    assert from_last.meta["iteration"] == 12 and from_last.meta["checkpoint"] == str(last)
    np.testing.assert_array_equal(from_last(obs), final(obs))
    assert not np.allclose(load_any(first)(obs), final(obs))  # iteration 6's own actor
    from_last.save(tmp_path / "p.msgpack")  # and it saves as a policy file
    np.testing.assert_array_equal(load_policy(tmp_path / "p.msgpack")[0](obs), final(obs))


def test_a_run_started_from_a_checkpoint_trains_as_the_resumed_run(tmp_path, straight):
    run = tmp_path / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    t.run(30, callback=lambda info: info["iteration"] < 15)
    t.close()
    ckpt = list_checkpoints(run)[-1]  # iteration 10
    fork = DSACT.load(ckpt, run_dir=tmp_path / "fork")
    assert fork.iteration == 10 and fork.warmup_steps_left == 0  # the buffer came along
    fork.learn(iterations=20)
    fork.close()
    assert progress_rows(tmp_path / "fork") == straight[1:]  # its own log: iterations 20, 30
    assert progress_rows(run) == straight[:1]  # the source run is untouched


def test_a_run_from_a_checkpoint_takes_new_settings_and_its_buffer(tmp_path, straight):
    run = tmp_path / "run"
    ckpt = _checkpoint_at_10(run)
    arrays, meta = load_arrays(ckpt)
    held = len(arrays["buffer/data/obs"])
    assert meta["buffer_included"] and held >= 200  # the warm-up's at least
    fork = DSACT.load(ckpt, run_dir=tmp_path / "fork", risk_lambda=0.5, eval_every=5)
    assert fork.config.algo.risk_lambda == 0.5 and fork.config.run.eval_every == 5
    fork.learn(iterations=10)
    assert len(fork._trainer.buffer) == held + 10 * fork.config.run.samples_per_iteration
    fork.close()
    rows = progress_rows(tmp_path / "fork")
    assert [int(r["iteration"]) for r in rows] == [15, 20]
    assert rows[-1] != straight[1]  # the cautious actor learned something else
    with pytest.raises(ValueError, match="replay buffer does not fit"):
        DSACT.load(ckpt, run_dir=tmp_path / "small", buffer_size=held - 1).setup()
    assert not (tmp_path / "small").exists()  # the failed start left nothing behind
    with pytest.raises(ValueError, match="no warm-up"):
        DSACT.load(ckpt, run_dir=tmp_path / "x", random_warmup=True)


def test_the_cli_starts_a_run_from_a_checkpoint(tmp_path, capsys):
    from dsact.cli import main

    run = tmp_path / "run"
    ckpt = _checkpoint_at_10(run)
    code = main(["train", "--init-from", str(ckpt), "--iterations", "10", "--out", str(tmp_path),
                 "--run-name", "fork", "--no-progress", "--no-tensorboard"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert f"from {ckpt} at iteration 10" in out.out and "warm-up 0" in out.out
    assert [int(r["iteration"]) for r in progress_rows(tmp_path / "fork")] == [20]
    assert main(["train", "--resume", str(run), "--init-from", str(ckpt)]) == 2
    assert "--resume takes only --iterations" in capsys.readouterr().err


def test_a_truncated_newest_checkpoint_falls_back_to_the_one_before(tmp_path, straight, capsys):
    run = tmp_path / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    t.run(30, callback=lambda info: info["iteration"] < 20)  # checkpoints at 10 and 20
    t.close()
    ten, twenty = list_checkpoints(run)
    twenty.write_bytes(twenty.read_bytes()[:1000])  # a torn copy, a disk error
    config_before = (run / "config.json").read_bytes()
    with pytest.raises(ValueError, match="cannot be 5"):
        resume_run(run, iterations=5)  # refused: nothing changes, not even the damaged file
    assert (run / "config.json").read_bytes() == config_before and twenty.is_file()
    resumed = resume_run(run, iterations=30)
    err = capsys.readouterr().err
    assert twenty.name in err and f"resuming from {ten.name} instead" in err
    assert resumed.iteration == 10 and not twenty.exists()
    assert (twenty.parent / (twenty.name + ".damaged")).is_file()  # kept to look at
    resumed.run(30)
    resumed.close()
    assert progress_rows(run) == straight


def test_resume_at_the_stop_point_writes_the_final_policy(tmp_path, capsys):
    from dsact.cli import main

    run = tmp_path / "run"
    t = Trainer(build_config(iterations=30, **HP), run)
    with pytest.raises(TrainingInterrupted):
        t.run(30, callback=_stop_at(12))
    t.close()
    assert not (run / "policy_final.msgpack").exists()
    assert main(["eval", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "ckpt_000000013.msgpack" in err and "--resume" in err and "--policy" not in err
    assert main(["train", "--resume", str(run), "--iterations", "13"]) == 0
    assert "wrote policy_final.msgpack" in capsys.readouterr().out
    assert (run / "policy_final.msgpack").is_file() and (run / "learning_curve.png").is_file()
    assert main(["train", "--resume", str(run), "--env", "CartPole-v1"]) == 2
    assert "(got --env)" in capsys.readouterr().err
