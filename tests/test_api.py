"""The Python API's Stable-Baselines3 surface and the trainer's own state."""

import gymnasium as gym
import numpy as np
import pytest

from dsact import DSACT, Policy, load_policy
from dsact.config import ConfigError, build_config
from dsact.training import make_trainer, resume_run

from conftest import PointEnv, progress_rows


def _model(tmp_path, tiny_hparams, **kw):
    return DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run",
                 **{**tiny_hparams, "checkpoint_every": 0, **kw})


def test_predict_returns_action_and_state_as_sb3(tmp_path, tiny_hparams):
    m = _model(tmp_path, tiny_hparams)
    m.learn(iterations=3)
    obs = np.array([0.5, 0.0], np.float32)
    action, state = m.predict(obs)  # SB3's idiom
    assert action.shape == (1,) and state is None
    token = object()
    batch, same = m.predict(np.zeros((4, 2), np.float32), state=token, episode_start=np.ones(4))
    assert batch.shape == (4, 1) and same is token  # not recurrent: the state passes through
    np.testing.assert_array_equal(m.predict(obs, deterministic=True)[0], action)
    noisy = np.stack([m.predict(obs, deterministic=False)[0] for _ in range(5)])
    assert len(np.unique(noisy)) > 1 and np.all(np.abs(noisy) <= 1)
    with pytest.raises(ValueError, match=r"expects \(2,\) or \(n, 2\)"):
        m.predict(np.zeros(3))
    m.close()


def test_learn_counts_env_steps_like_sb3(tmp_path, tiny_hparams):
    m = _model(tmp_path, tiny_hparams)  # paper protocol: 20 env steps per iteration, warm-up 200
    m.learn(total_timesteps=401)  # 200 warm-up + 11 iterations (201 steps, rounded up)
    assert (m.num_timesteps, m._trainer.iteration) == (420, 11)
    m.learn(100)  # positional, as SB3: 5 more iterations
    assert (m.num_timesteps, m._trainer.iteration) == (520, 16)
    m.learn(iterations=2)  # the paper's unit
    assert (m.num_timesteps, m._trainer.iteration) == (560, 18)
    for bad, kw in [("one of them", {}), ("one of them", dict(total_timesteps=5, iterations=5)),
                    ("total_timesteps must be a positive integer", dict(total_timesteps=0)),
                    ("iterations must be a positive integer", dict(iterations=2.5))]:
        with pytest.raises(ConfigError, match=bad):
            m.learn(**kw)
    m.close()


def test_learn_total_timesteps_on_policy_runs_whole_batches(tmp_path, tiny_hparams):
    hp = {k: v for k, v in tiny_hparams.items() if k != "warmup"}
    m = _model(tmp_path, hp, algo="ppo", rollout_steps=100, batch_size=50, ppo_epochs=2)
    m.learn(total_timesteps=150)  # 2 batches of 100 steps, 2 epochs x 2 minibatches each
    assert (m.num_timesteps, m._trainer.iteration) == (200, 8)
    m.close()


def test_get_env_and_the_exported_policy(tmp_path, tiny_hparams):
    m = _model(tmp_path, tiny_hparams)
    assert m.get_env() is None  # nothing made yet
    with pytest.raises(RuntimeError, match="no parameters yet"):
        m.policy
    m.learn(iterations=2)
    assert isinstance(m.get_env(), gym.Env) and m.get_env().observation_space.shape == (2,)
    policy = m.policy
    assert isinstance(policy, Policy)
    obs = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    np.testing.assert_array_equal(policy(obs), m.predict(obs)[0])
    before = policy(obs)
    policy.save(tmp_path / "policy.msgpack")
    loaded, meta = load_policy(tmp_path / "policy.msgpack")
    np.testing.assert_array_equal(loaded(obs), before)
    assert meta["config"]["run"]["algo"] == "dsac-t" and loaded.predict(obs)[1] is None
    m.learn(iterations=4)  # the same policy object acts with the newest parameters
    assert not np.array_equal(policy(obs), before)
    np.testing.assert_array_equal(policy(obs), m.predict(obs)[0])
    m.close()
    env = gym.make("dsact-test/Point-v0")
    mine = DSACT(env, seed=0, run_dir=tmp_path / "mine", **tiny_hparams)
    assert mine.get_env() is env


def test_load_takes_run_settings_but_refuses_what_the_algorithm_does_not_read(tmp_path, tiny_hparams):
    m = _model(tmp_path, tiny_hparams)
    m.learn(iterations=2)
    path = m.save(tmp_path / "m.dsact")
    m.close()
    again = DSACT.load(path, out=str(tmp_path / "more"), eval_every=5)
    assert again.config.run.eval_every == 5 and again.config.run.run_name is None
    with pytest.raises(ConfigError, match="dsac-t does not read --gae-lambda"):
        DSACT.load(path, gae_lambda=0.9)


# --- the trainer owns its state -------------------------------------------------------------

@pytest.mark.parametrize("algo", ["dsac-t", "ppo"])
def test_state_dict_round_trip_continues_exactly(tmp_path, tiny_hparams, algo):
    hp = dict(tiny_hparams, eval_every=5)
    if algo == "ppo":
        hp.pop("warmup")
        hp.update(rollout_steps=40, batch_size=20, ppo_epochs=1)  # 2 iterations per batch
    cfg = build_config(env_id="dsact-test/Point-v0", algo=algo, iterations=20, seed=4,
                       checkpoint_every=0, **hp)
    a = make_trainer(cfg, tmp_path / "a")
    a.run(10)
    arrays, meta = a.state_dict()
    assert any(k.startswith("state/") for k in arrays) and meta["iteration"] == 10
    assert any(k.startswith("buffer/") for k in arrays) == (algo == "dsac-t")
    a.restart_episodes()  # as a checkpoint does
    b = make_trainer(cfg, tmp_path / "b")
    b.load_state_dict(arrays, meta)
    assert (b.iteration, b.env_steps) == (a.iteration, a.env_steps)
    a.run(20)
    b.run(20)
    a.close()
    b.close()
    assert progress_rows(tmp_path / "a") == progress_rows(tmp_path / "b")
    assert len(progress_rows(tmp_path / "a")) == 4


@pytest.mark.slow
def test_updates_per_iteration_above_one_in_the_trainer(tmp_path, tiny_hparams):
    def run(name, **kw):
        cfg = build_config(env_id="dsact-test/Point-v0", iterations=10, seed=2,
                           updates_per_iteration=3, checkpoint_every=5,
                           **{**tiny_hparams, "eval_every": 5, **kw})
        t = make_trainer(cfg, tmp_path / name)
        t.run(10)
        t.close()
        return t

    t = run("a")
    # 10 iterations x 3 updates; the actor every second update (policy delay 2)
    assert (int(t.state.step), int(t.state.actor_steps)) == (30, 15)
    assert all(np.isfinite(r["actor_loss"]) and np.isfinite(r["critic_loss"]) for r in t.history)
    assert progress_rows(tmp_path / "a") == progress_rows(run("b").run_dir)  # deterministic
    first = make_trainer(build_config(env_id="dsact-test/Point-v0", iterations=5, seed=2,
                                      updates_per_iteration=3, checkpoint_every=5,
                                      **{**tiny_hparams, "eval_every": 5}), tmp_path / "c")
    first.run(5)
    first.close()
    resumed = resume_run(tmp_path / "c", 10)
    resumed.run(10)
    resumed.close()
    assert progress_rows(tmp_path / "a") == progress_rows(tmp_path / "c")  # exact resume with k = 3


def test_device_acting_in_the_trainer(tmp_path, tiny_hparams):
    def run(name, host):
        cfg = build_config(env_id="dsact-test/Point-v0", iterations=10, seed=5, host_acting=host,
                           checkpoint_every=0, **tiny_hparams)
        t = make_trainer(cfg, tmp_path / name)
        t.run(10)
        t.close()
        return t

    dev, dev2, host = run("dev", False), run("dev2", False), run("host", True)
    assert dev.act_calls == 10 * 20 and host.act_calls == 0  # one jitted call per env step
    assert progress_rows(tmp_path / "dev") == progress_rows(tmp_path / "dev2")  # deterministic
    assert dev.env_steps == host.env_steps == 200 + 10 * 20
    assert progress_rows(tmp_path / "dev") != progress_rows(tmp_path / "host")  # different noise, as documented


def test_evaluate_policy_takes_models_policies_files_and_envs(tmp_path, tiny_hparams):
    from dsact import evaluate_policy
    from dsact.policy.export import export_npz

    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run", **tiny_hparams)
    m.learn(iterations=10)
    m.close()
    mean, std = evaluate_policy(m, n_eval_episodes=3, seed=4)
    returns = evaluate_policy(tmp_path / "run" / "policy_final.msgpack", n_eval_episodes=3,
                              seed=4, return_episode_rewards=True)
    assert len(returns) == 3 and mean == pytest.approx(np.mean(returns), rel=1e-12)
    assert std == pytest.approx(np.std(returns), rel=1e-12)
    npz = export_npz(m.policy, tmp_path / "p.npz")
    np.testing.assert_allclose(evaluate_policy(npz, n_eval_episodes=3, seed=4,
                                               return_episode_rewards=True), returns, atol=1e-3)
    # an env instance plays the episodes in turn from the same start states (acting on
    # batches of 1 instead of 3 rounds the matmuls differently: equal to 1e-6)
    np.testing.assert_allclose(evaluate_policy(m, PointEnv(), n_eval_episodes=3, seed=4,
                                               return_episode_rewards=True), returns, rtol=1e-6)
    with pytest.raises(ConfigError, match="n_eval_episodes must be a positive integer"):
        evaluate_policy(m, n_eval_episodes=0)


def test_resume_through_the_api_continues_the_run_exactly(tmp_path, tiny_hparams):
    hp = dict(tiny_hparams, checkpoint_every=10)
    straight = DSACT("dsact-test/Point-v0", seed=2, run_dir=tmp_path / "a", **hp)
    straight.learn(iterations=30)
    straight.close()
    first = DSACT("dsact-test/Point-v0", seed=2, run_dir=tmp_path / "b", **hp)
    first.learn(iterations=20)
    first.close()
    model = DSACT.resume(tmp_path / "b", iterations=30)
    assert model.iteration == 20 and model.resumed_from.name == "ckpt_000000020.msgpack"
    model.learn(iterations=30 - model.iteration)
    model.close()
    assert progress_rows(tmp_path / "b") == progress_rows(tmp_path / "a")
    with pytest.raises(ConfigError, match="cannot be 10"):
        DSACT.resume(tmp_path / "b", iterations=10)


def test_setup_claims_the_run_directory_before_learning(tmp_path, tiny_hparams):
    m = DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", **tiny_hparams).setup()
    assert (tmp_path / "run" / "config.json").is_file()
    assert m.warmup_steps_left == 200 and m.iteration == 0
    with pytest.raises(ConfigError, match="in use by another training run"):
        DSACT("dsact-test/Point-v0", run_dir=tmp_path / "run", overwrite=True,
              **tiny_hparams).setup()
    m.close()
