"""End to end: sampler semantics, determinism, save/load, a learning smoke test."""

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT, load_policy
from dsact.sampling.vector import VectorSampler

from conftest import progress_rows


def test_truncated_transition_keeps_final_obs_and_bootstraps():
    sampler = VectorSampler([lambda: gym.make("dsact-test/Point-v0")], seed=0, env_id="point")
    out = sampler.collect(45, lambda obs: np.zeros((len(obs), 1), np.float32))
    # step 40 (index 39) is a time-limit cut: stored as NOT terminated, with the true last obs
    assert out["terminated"].sum() == 0
    assert out["next_obs"][39][1] == pytest.approx(1.0)  # t/40 of the final state
    assert out["obs"][40][1] == 0.0  # the next stored obs is the reset one
    np.testing.assert_array_equal(out["next_obs"][:39], out["obs"][1:40])
    assert len(sampler.pop_episode_returns()) == 1


def test_terminated_transition_is_marked():
    sampler = VectorSampler([lambda: gym.make("dsact-test/PointTerminating-v0")], 0, "pt")
    out = sampler.collect(12, lambda obs: np.zeros((len(obs), 1), np.float32))
    np.testing.assert_array_equal(np.flatnonzero(out["terminated"]), [4, 9])


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "dsact-test/PointTerminating-v0"])
def test_single_env_path_matches_the_vector_env(env_id):
    # One env skips SyncVectorEnv; across truncations and terminations it must store exactly
    # what the vector env stores.
    outs, returns = [], []
    for vector in (False, True):
        sampler = VectorSampler([lambda: gym.make(env_id)], seed=3, env_id=env_id,
                                vector_env=vector)
        rng = np.random.default_rng(0)
        outs.append(sampler.collect(450, lambda obs: rng.uniform(-1, 1, (len(obs), 1)).astype(
            np.float32)))
        returns.append(sampler.pop_episode_returns())
        sampler.close()
    assert returns[0] == returns[1] and len(returns[0]) >= 2
    for k in outs[0]:
        assert outs[0][k].dtype == outs[1][k].dtype
        np.testing.assert_array_equal(outs[0][k], outs[1][k])


def test_reward_scale_applies_to_storage_not_to_logged_returns():
    fns = [lambda: gym.make("dsact-test/Point-v0")]
    a = VectorSampler(fns, 0, "p", reward_scale=1.0).collect(40, lambda o: np.ones((1, 1)))
    s2 = VectorSampler(fns, 0, "p", reward_scale=10.0)
    b = s2.collect(40, lambda o: np.ones((1, 1)))
    np.testing.assert_allclose(b["reward"], 10 * a["reward"], rtol=1e-6)
    assert s2.pop_episode_returns()[0] == pytest.approx(float(a["reward"].sum()), rel=1e-5)


@pytest.mark.slow
def test_same_seed_gives_identical_progress(tmp_path, tiny_hparams):
    rows = []
    for i in range(2):
        m = DSACT("Pendulum-v1", seed=3, run_dir=tmp_path / f"r{i}", **tiny_hparams)
        m.learn(iterations=30)
        m.close()
        rows.append(progress_rows(tmp_path / f"r{i}" / "progress.csv"))
    assert len(rows[0]) == 3
    assert rows[0] == rows[1]
    other = DSACT("Pendulum-v1", seed=4, run_dir=tmp_path / "r2", **tiny_hparams)
    other.learn(iterations=30)
    other.close()
    assert progress_rows(tmp_path / "r2" / "progress.csv") != rows[0]


def test_run_directory_contents(tmp_path, tiny_hparams):
    m = DSACT("Pendulum-v1", seed=0, run_dir=tmp_path / "run", **{**tiny_hparams, "tensorboard": True})
    m.learn(iterations=20)
    m.close()
    run = tmp_path / "run"
    for name in ("config.json", "progress.csv", "policy_final.msgpack", "policy_best.msgpack",
                 "learning_curve.png"):
        assert (run / name).stat().st_size > 0, name
    assert any((run / "tb").iterdir())
    header = open(run / "progress.csv").readline().strip().split(",")
    for col in ("iteration", "env_steps", "wall_s", "eval_s", "eval_return_mean", "eval_return_std",
                "critic_loss", "actor_loss", "alpha", "q_mean_1", "q_mean_2", "sigma_mean_1",
                "b_1", "b_2", "omega_1", "omega_2", "entropy"):
        assert col in header, col
    act, meta = load_policy(run / "policy_final.msgpack")
    assert meta["env"]["env_id"] == "Pendulum-v1" and meta["iteration"] == 20
    obs = np.zeros((3, 3), np.float32)
    np.testing.assert_array_equal(act(obs), m.predict(obs)[0])


def test_save_load_round_trip_gives_identical_actions(tmp_path, tiny_hparams):
    m = DSACT("Pendulum-v1", seed=0, run_dir=tmp_path / "run", **tiny_hparams)
    m.learn(iterations=12)
    path = m.save(tmp_path / "model.dsact")
    obs = np.random.default_rng(0).normal(size=(16, 3)).astype(np.float32)
    loaded = DSACT.load(path, out=str(tmp_path))
    np.testing.assert_array_equal(m.predict(obs)[0], loaded.predict(obs)[0])
    np.testing.assert_array_equal(m.predict(obs[0])[0], loaded.predict(obs[0])[0])
    assert loaded.config.algo == m.config.algo and loaded.config.run.seed == m.config.run.seed
    # stochastic actions differ from deterministic ones but stay in bounds
    s = loaded.predict(obs, deterministic=False)[0]
    assert np.all(np.abs(s) <= 2.0) and not np.array_equal(s, loaded.predict(obs)[0])
    m.close()


def test_vector_env_splits_samples_per_iteration(tmp_path, tiny_hparams):
    m = DSACT("Pendulum-v1", seed=0, num_envs=4, run_dir=tmp_path / "run", **tiny_hparams)
    m.learn(iterations=10)
    m.close()
    row = m.history[-1]
    # warm-up 200 samples (50 steps of 4 envs), then 10 iterations x 20 samples
    assert row["iteration"] == 10 and row["env_steps"] == 200 + 10 * 20


def test_each_evaluation_draws_its_own_reproducible_start_states():
    from dsact.evaluate import Evaluator

    ev = Evaluator([lambda: gym.make("Pendulum-v1") for _ in range(3)], 5, seed=7,
                   env_id="Pendulum-v1")
    assert ev.start_seeds(200) == ev.start_seeds(200)  # reproducible (and so on resume)
    assert set(ev.start_seeds(200)).isdisjoint(ev.start_seeds(400))  # fresh per evaluation

    def first_obs(index):
        seen = []
        ev.run(lambda obs: (seen.append(obs.copy()), np.zeros((len(obs), 1), np.float32))[1],
               max_steps=1, index=index)
        return np.concatenate(seen)  # 5 episodes: a round of 3 envs, then one of 2

    a, b, c = first_obs(200), first_obs(200), first_obs(400)
    assert a.shape == (5, 3) and len(np.unique(a[:, 0])) == 5
    np.testing.assert_array_equal(a, b)
    assert not np.isclose(a, c).all(axis=1).any()
    ev.close()


@pytest.mark.parametrize("policy_delay", [1, 2])
def test_a_run_traces_each_update_program_once(tmp_path, tiny_hparams, policy_delay):
    # The log's column names come from tracing the loop's own first call, which jit keeps: a
    # run start traces the step once per program (one per phase of the policy-delay cycle),
    # not once more for the names (seconds of a user's wall time on a slow CPU).
    m = DSACT("Pendulum-v1", seed=0, run_dir=tmp_path / "run",
              **{**tiny_hparams, "policy_delay": policy_delay})
    algo = m._get_trainer().algo
    traced, step = [], algo._step
    algo._step = lambda *a, **k: (traced.append(k.get("phase")), step(*a, **k))[1]
    m.learn(iterations=12)
    assert sorted(traced) == list(range(policy_delay))
    header = open(tmp_path / "run" / "progress.csv").readline().strip().split(",")
    assert {"critic_loss", "actor_loss", "alpha", "b_1", "omega_2"} <= set(header)
    m.close()
