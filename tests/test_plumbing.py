"""The plumbing around the maths, stated as the behaviour a user relies on: each logged
return is its own episode's, checkpoints keep the newest files, a resume never replaces the
best policy with a worse one, files are checked in both formats, a failed write leaves
nothing, the frame-once buffer's next frames survive chunk boundaries and checkpoints, and
the robot charges what its docstring says."""

import json
import math

import msgpack
import numpy as np
import pytest

from dsact import DSACT
from dsact.sampling.replay import FrameReplayBuffer, ReplayBuffer
from dsact.sampling.vector import VectorSampler

from conftest import PixelPointEnv, PointEnv

TINY = dict(hidden_sizes=(32, 32), batch_size=32, warmup=100, eval_episodes=2, progress=False,
            tensorboard=False)


def _episode_returns_by_hand(seed: int, episodes: int, policy) -> list[float]:
    """The returns of a PointEnv's episodes played one after the other, summed here."""
    env, out = PointEnv(), []
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while len(out) < episodes:
        obs, r, term, trunc, _ = env.step(policy(obs[None])[0])
        total += r
        if term or trunc:
            out.append(total)
            total = 0.0
            obs, _ = env.reset()
    return out


def _toward_zero(obs):
    return -np.sign(obs[:, :1]).astype(np.float32)


# --- the sampler's counters ------------------------------------------------------------------

def test_each_logged_training_return_is_that_episodes_own():
    """Three 40-step episodes collected in chunks of 25 steps (so episodes cross chunk
    boundaries), with rewards scaled by 10 for storage: the logged returns are each
    episode's own, unscaled sum."""
    s = VectorSampler([PointEnv], seed=3, env_id="point", reward_scale=10.0)
    stored = []
    for _ in range(5):  # 125 steps
        stored.append(s.collect(25, _toward_zero)["reward"])
    returns = s.pop_episode_returns()
    assert returns == pytest.approx(_episode_returns_by_hand(3, 3, _toward_zero), rel=1e-12)
    assert s.pop_episode_returns() == []  # popped once
    assert np.sum(np.concatenate(stored)[:120]) == pytest.approx(10 * sum(returns), rel=1e-5)
    assert s.env_steps == 125


def test_a_restart_ends_the_episodes_and_their_partial_returns():
    s = VectorSampler([PointEnv], seed=3, env_id="point")
    s.collect(30, _toward_zero)  # 30 steps into the first episode
    s.restart(seed=11)
    s.collect(40, _toward_zero)  # one whole episode from the restart
    assert s.pop_episode_returns() == pytest.approx(
        _episode_returns_by_hand(11, 1, _toward_zero), rel=1e-12)


def test_finished_returns_survive_a_checkpoint_of_the_counters():
    s = VectorSampler([PointEnv], seed=3, env_id="point")
    s.collect(90, _toward_zero)  # two episodes finished, not popped
    state = json.loads(json.dumps(s.state_dict()))
    other = VectorSampler([PointEnv], seed=0, env_id="point")
    other.load_state_dict(state)
    assert other.env_steps == 90
    assert other.pop_episode_returns() == s.pop_episode_returns() and len(state["finished_returns"]) == 2


def test_env_steps_count_every_env():
    s = VectorSampler([PointEnv, PointEnv], seed=0, env_id="point")
    s.collect(3, lambda obs: np.zeros((len(obs), 1), np.float32))
    assert s.env_steps == 6


def test_a_time_limit_cut_is_stored_as_such_with_the_true_last_observation():
    s = VectorSampler([PointEnv], seed=0, env_id="point")  # truncates after 40 steps
    data = s.collect(41, _toward_zero)
    assert data["terminated"].sum() == 0  # a cut is not an end: the learner bootstraps there
    assert data["next_obs"][39][1] == pytest.approx(1.0)  # t / 40 of the last step, not a reset
    assert data["obs"][40][1] == 0.0  # the next episode starts afresh
    ends = VectorSampler([lambda: PointEnv(terminate_at=5)], seed=0, env_id="point")
    flags = ends.collect(10, _toward_zero)["terminated"]
    assert flags.tolist() == [0, 0, 0, 0, 1] * 2


# --- the trainer's bookkeeping across checkpoints and resumes ---------------------------------

class _RecordingPoint(PointEnv):
    """PointEnv that records its own episodes' returns (as the env sees them)."""

    def __init__(self):
        super().__init__()
        self.returns, self._total = [], 0.0

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        self._total += r
        if term or trunc:
            self.returns.append(self._total)
            self._total = 0.0
        return obs, r, term, trunc, info


def test_the_logged_training_return_is_the_mean_of_the_episodes_since_the_last_row(tmp_path):
    env = _RecordingPoint()
    m = DSACT(env, eval_env=PointEnv(), run_dir=tmp_path / "run", eval_every=10, seed=1,
              **{**TINY, "warmup": 40})
    m.learn(iterations=30)  # 20 env steps an iteration: 5 episodes between two rows
    m.close()
    rows = m.history
    # the warm-up's episode (its 40 steps) is not in the first row; then 5 episodes a row
    done = env.returns[1:]
    assert len(rows) == 3 and len(done) == 15
    for k, row in enumerate(rows):
        assert row["train_return_mean"] == pytest.approx(np.mean(done[5 * k:5 * k + 5]), rel=1e-9)


def test_checkpoint_rotation_keeps_the_newest_files(tmp_path):
    from dsact.runs.checkpoint import list_checkpoints

    m = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", eval_every=5, checkpoint_every=5,
              keep_checkpoints=2, **TINY)
    m.learn(iterations=20)
    m.close()
    assert [p.name for p in list_checkpoints(tmp_path / "run")] == [
        "ckpt_000000015.msgpack", "ckpt_000000020.msgpack"]


def test_a_resume_never_replaces_the_best_policy_with_a_worse_one(tmp_path):
    from dsact.runs.serialization import read_meta

    hp = dict(TINY, eval_every=5, checkpoint_every=10, seed=4)
    first = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", **hp)
    first.learn(iterations=20)
    first.close()
    model = DSACT.resume(tmp_path / "run", iterations=40)
    model.learn(iterations=20)
    model.close()
    rows = model.history
    assert [r["iteration"] for r in rows] == list(range(5, 45, 5))
    best = max(rows, key=lambda r: r["eval_return_mean"])  # the first of equals
    meta = read_meta(tmp_path / "run" / "policy_best.msgpack")
    assert meta["iteration"] == best["iteration"] and meta["env_steps"] == best["env_steps"]


# --- files -------------------------------------------------------------------------------------

def _v1_file(path, arrays: dict, meta: dict, tamper: bool = False):
    """A file of the first format: one msgpack payload and its SHA-256."""
    import hashlib

    inner = {"arrays": {k: {"dtype": v.dtype.name, "shape": list(v.shape), "data": v.tobytes()}
                        for k, v in arrays.items()}, "meta": meta}
    payload = msgpack.packb(inner, use_bin_type=True)
    digest = hashlib.sha256(payload).hexdigest()
    if tamper:
        payload = payload[:-1] + bytes([payload[-1] ^ 1])
    path.write_bytes(msgpack.packb({"format": "dsact", "version": 1, "payload": payload,
                                    "sha256": digest}, use_bin_type=True))


def test_both_file_formats_refuse_what_was_changed(tmp_path):
    from dsact.runs.serialization import FORMAT, FileFormatError, load_arrays, save_arrays

    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3)}
    assert FORMAT == "dsact"
    _v1_file(tmp_path / "old.msgpack", arrays, {"kind": "policy"})
    got, meta = load_arrays(tmp_path / "old.msgpack")  # the older format still loads...
    np.testing.assert_array_equal(got["a"], arrays["a"])
    _v1_file(tmp_path / "bad.msgpack", arrays, {"kind": "policy"}, tamper=True)
    with pytest.raises(FileFormatError, match="checksum mismatch"):  # ...but not when changed
        load_arrays(tmp_path / "bad.msgpack")
    save_arrays(tmp_path / "new.msgpack", arrays, {"kind": "policy"})
    raw = (tmp_path / "new.msgpack").read_bytes()
    (tmp_path / "long.msgpack").write_bytes(raw + b"\0")
    with pytest.raises(FileFormatError, match="trailing bytes"):
        load_arrays(tmp_path / "long.msgpack")
    flipped = bytearray(raw)
    flipped[-40] ^= 1  # a byte of the array data
    (tmp_path / "flip.msgpack").write_bytes(bytes(flipped))
    with pytest.raises(FileFormatError, match="checksum mismatch"):
        load_arrays(tmp_path / "flip.msgpack")


def test_a_failed_atomic_write_leaves_no_temporary_file(tmp_path):
    from dsact.runs.serialization import atomic_file

    (tmp_path / "keep.bin").write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_file(tmp_path / "keep.bin") as f:
            f.write(b"x" * 1_000_000)
            raise RuntimeError("disk full, say")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.bin"]
    assert (tmp_path / "keep.bin").read_bytes() == b"old"


# --- the frame-once buffer at every boundary ---------------------------------------------------

@pytest.mark.parametrize("num_envs", [1, 2])
def test_frame_buffer_next_frames_across_chunks_and_a_checkpoint(num_envs):
    """Chunks of 7 steps (episodes of 40 and 5 steps end inside them), a checkpoint of the
    buffer half-way (continued in a new buffer, as a resumed run does) and a ring that wraps:
    every stored transition's next frame is the one the env returned."""
    fns = [PixelPointEnv, lambda: PixelPointEnv(terminate_at=5)][:num_envs]
    s = VectorSampler(fns, seed=0, env_id="pixels", obs_shape=(96, 96, 3))
    spec = {"obs": ((96, 96, 3), np.uint8), "action": ((1,), np.float32),
            "reward": ((), np.float32), "next_obs": ((96, 96, 3), np.uint8),
            "terminated": ((), np.float32)}
    cap = 101 * num_envs
    frames, plain = FrameReplayBuffer(cap, spec, stride=num_envs), ReplayBuffer(cap, spec)
    rng = np.random.default_rng(0)
    act = lambda obs: rng.uniform(-1, 1, (len(obs), 1)).astype(np.float32)  # noqa: E731
    for chunk in range(30):
        data = s.collect(7, act)
        frames.add(data)
        plain.add(data)
        if chunk == 12:
            resumed = FrameReplayBuffer(cap, spec, stride=num_envs)
            resumed.load_state_dict(frames.state_dict())
            frames = resumed
    assert len(frames) == len(plain) == cap
    got = frames._next_frames(np.arange(cap))
    np.testing.assert_array_equal(got, plain._data["next_obs"][:cap])


# --- the robot's reward ------------------------------------------------------------------------

def test_the_robot_charges_the_speed_along_the_path_not_the_speed():
    """At v_ref across the path (heading error 90 degrees) the speed cost is that of standing
    still: circling is not progress (the env's docstring)."""
    from dsact.envs.robot import MobileRobotEnv, RewardWeights

    w = RewardWeights(lateral=0.0, heading=0.0, acc=0.0, alpha=0.0, proximity=0.0)
    env = MobileRobotEnv(n_obstacles=0, weights=w)
    env.reset(seed=0)
    p = env.p
    env.state = np.array([1.0, 0.0, math.pi / 2, p.v_ref, 0.0])  # on the path, heading across it
    _, r_across, *_ = env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.state = np.array([1.0, 0.0, 0.0, p.v_ref, 0.0])
    _, r_along, *_ = env.step(np.zeros(2, np.float32))
    assert r_along == pytest.approx(0.0, abs=1e-9)
    assert r_across == pytest.approx(-w.speed * p.v_ref ** 2, rel=1e-2)


def test_a_drive_that_collides_at_the_end_is_no_success():
    from dsact.envs.robot import MobileRobotEnv, Obstacle

    env = MobileRobotEnv(n_obstacles=0)
    env.reset(seed=0)
    end = env.path.length
    env.state = np.array([end - 0.01, 0.0, 0.0, 0.1, 0.0])
    env.obstacles = [Obstacle(np.array([end, 0.0]), np.zeros(2), 0.0, env.p.obstacle_radius)]
    *_, term, _, info = env.step(np.zeros(2, np.float32))
    assert term and info["collision"] and not info["success"]


def test_the_frame_buffer_keeps_about_one_pooled_frame_per_episode_across_chunks_and_resumes():
    """A step's next frame is pooled only while it is the newest; once the next chunk
    arrives (also after a checkpoint was restored) only episode ends stay pooled."""
    s = VectorSampler([PixelPointEnv], seed=0, env_id="pixels", obs_shape=(96, 96, 3))
    spec = {"obs": ((96, 96, 3), np.uint8), "action": ((1,), np.float32),
            "reward": ((), np.float32), "next_obs": ((96, 96, 3), np.uint8),
            "terminated": ((), np.float32)}
    straight = FrameReplayBuffer(1000, spec)
    resumed = FrameReplayBuffer(1000, spec)
    for chunk in range(40):  # 280 steps in chunks of 7: 7 episode ends
        data = s.collect(7, lambda obs: np.zeros((len(obs), 1), np.float32))
        straight.add(data)
        resumed.add(data)
        if chunk in (10, 25):  # a checkpoint of the buffer, continued in a new one
            again = FrameReplayBuffer(1000, spec)
            again.load_state_dict(resumed.state_dict())
            resumed = again
    assert straight.pool_frames <= 280 // 40 + 1  # the episode ends and the newest step
    assert resumed.pool_frames == straight.pool_frames
    idx = np.arange(len(straight))
    np.testing.assert_array_equal(resumed._next_frames(idx), straight._next_frames(idx))


class _RecordActions(PointEnv):
    def __init__(self):
        super().__init__(low=-np.inf, high=np.inf)
        self.received = []

    def step(self, action):
        self.received.append(np.array(action))
        return super().step(np.clip(action, -1, 1))


def test_declared_action_bounds_clip_what_reaches_the_env():
    from dsact.envs import with_action_bounds

    inner = _RecordActions()
    env = with_action_bounds(inner, -0.5, 0.25)
    env.reset(seed=0)
    for a in (5.0, -5.0, 0.1):
        env.step(np.array([a], np.float32))
    assert [float(r[0]) for r in inner.received] == [0.25, -0.5, pytest.approx(0.1)]


def test_a_file_declaring_an_array_of_objects_is_refused(tmp_path):
    """A file is data, never code: an array whose header declares a dtype other than
    numbers and booleans (objects, which numpy would fill with raw pointers) is refused,
    even with a valid checksum."""
    import hashlib

    from dsact.runs.serialization import FORMAT, MAGIC, FileFormatError, load_arrays

    data = bytes(8)
    header = msgpack.packb({"format": FORMAT, "version": 2, "meta": {},
                            "arrays": [["a", "object", [1], 8]]}, use_bin_type=True)
    raw_len = len(header).to_bytes(8, "little")
    digest = hashlib.sha256(MAGIC + raw_len + header + data).digest()
    (tmp_path / "obj.msgpack").write_bytes(MAGIC + raw_len + header + data + digest)
    with pytest.raises(FileFormatError, match="disallowed dtype 'object'"):
        load_arrays(tmp_path / "obj.msgpack")


class _PhaseProbe:
    """An algorithm whose update also reports its phase (the updates done before it), so a
    test can tell which updates a logged row averages."""

    def __init__(self, algo):
        self._algo = algo

    def __getattr__(self, name):
        return getattr(self._algo, name)

    def step(self, state, batch, donate=False, phase=None):
        import jax.numpy as jnp
        state, metrics = self._algo.step(state, batch, donate=donate, phase=phase)
        return state, {**metrics, "probe": jnp.float32(phase)}


def test_each_rows_training_columns_are_the_means_of_the_updates_since_the_last_row(
        tmp_path, monkeypatch):
    from dsact import registry

    real = registry.algorithm_for_run
    monkeypatch.setattr(registry, "algorithm_for_run", lambda c, s: _PhaseProbe(real(c, s)))
    m = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", eval_every=5, **TINY)
    m.learn(iterations=15)
    m.close()
    # rows at 5, 10, 15: the updates 0-4, 5-9 and 10-14
    assert [r["probe"] for r in m.history] == [2.0, 7.0, 12.0]


# --- the slow env of the scaling benchmark -----------------------------------------------------

def test_slow_pendulum_is_pendulum_whose_steps_last_10_ms():
    """Each step lasts at least its 10 ms (spent sleeping) and returns Pendulum's own step."""
    import time

    import gymnasium as gym

    from dsact.envs import make_env

    slow, plain = make_env("dsact/SlowPendulum-v1"), gym.make("Pendulum-v1")
    a, _ = slow.reset(seed=4)
    b, _ = plain.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(20):
        action = np.array([np.sin(k)], np.float32)
        out_a, out_b = slow.step(action), plain.step(action)
        np.testing.assert_array_equal(out_a[0], out_b[0])
        assert out_a[1:4] == out_b[1:4]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert wall >= 20 * 0.01 and cpu < 0.5 * wall  # the time is spent asleep
