"""DSAC-T and SAC on Discrete action spaces: the maths (D1)-(D4) of docs/algorithm.md by hand,
the host's categorical draw, the plumbing (warm-up, replay, checkpoints, policy files, npz and
ONNX exports, evaluation) and the refusals."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import DSACT, registry
from dsact.algos.batch import Batch
from dsact.algos.discrete import TARGET_ENTROPY_FRACTION, DiscreteDSAC, DiscreteSAC, pick
from dsact.config import build_config
from dsact.envs import IndexAction, env_spec, make_env
from dsact.errors import ConfigError
from dsact.policy.runtime import categorical_index
from dsact.runs.checkpoint import list_checkpoints
from dsact.sampling.vector import UniformPolicy
from dsact.training import Trainer, make_trainer, resume_run

from conftest import progress_rows

OBS, N, B = 4, 3, 16


def _algo(name="dsac-t", **kw):
    cfg = build_config(algo=name, hidden_sizes=(16, 16), **kw).algo
    return registry.make_algorithm(name, cfg, OBS, None, None, n_actions=N)


def _batch(seed):
    r = np.random.default_rng(seed)
    return Batch(jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.integers(0, N, (B, 1)), jnp.float32),
                 jnp.asarray(r.normal(size=B), jnp.float32),
                 jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(size=B) < 0.25, jnp.float32))


def test_a_discrete_space_is_one_action_index_and_its_algorithms_are_categorical():
    env = make_env("CartPole-v1")
    spec = env_spec("CartPole-v1", env.observation_space, env.action_space)
    assert (spec.n_actions, spec.act_low, spec.act_high, spec.act_dim) == (2, (0.0,), (1.0,), 1)
    assert isinstance(env, IndexAction)
    for action in (1, np.int64(1), np.array([1.0], np.float32)):  # every form the pipeline holds
        env.reset(seed=0)
        env.step(action)
    with pytest.raises(ConfigError, match="outside this env's 2 actions"):
        env.step(np.array([2.0]))
    assert type(_algo("dsac-t")) is DiscreteDSAC and type(_algo("sac")) is DiscreteSAC
    assert _algo().target_entropy == pytest.approx(TARGET_ENTROPY_FRACTION * np.log(N))
    assert spec.from_dict(spec.to_dict()) == spec
    assert "n_actions" not in env_spec("Pendulum-v1", *(lambda e: (e.observation_space, e.action_space))(
        gym.make("Pendulum-v1"))).to_dict()  # continuous files are unchanged


def test_the_targets_are_the_exact_soft_value_and_one_sampled_return():
    """(D1): y_q = r + gamma (1 - d) sum_a' pi(a') [min_i Q_i(s', a') - alpha log pi(a')];
    (D2): y_z from one a' ~ pi and the critic i_bar = argmin_i Q_i(s', a') at it."""
    algo = _algo(gamma=0.9)
    r = np.random.default_rng(3)
    q = r.normal(size=(2, B, N)).astype(np.float32)
    sigma = r.uniform(0.5, 2.0, (2, B, N)).astype(np.float32)
    logits = r.normal(size=(B, N))
    logp = (logits - np.log(np.exp(logits).sum(-1, keepdims=True))).astype(np.float32)
    reward, term = r.normal(size=B).astype(np.float32), (np.arange(B) % 4 == 0).astype(np.float32)
    alpha, key = 0.3, jax.random.PRNGKey(7)
    y_q, y_z = algo.expected_targets(jnp.asarray(q), jnp.asarray(sigma), jnp.asarray(logp),
                                     jnp.asarray(reward), jnp.asarray(term), alpha, key)
    p = np.exp(logp)
    soft = (p * (q.min(axis=0) - alpha * logp)).sum(-1)
    np.testing.assert_allclose(y_q, reward + 0.9 * (1 - term) * soft, rtol=1e-5, atol=1e-5)
    # the draws the target makes, repeated here
    k_act, k_z = jax.random.split(key)
    a = np.asarray(jax.random.categorical(k_act, jnp.asarray(logp), axis=-1))
    noise = np.clip(np.asarray(jax.random.normal(k_z, (B,))), -3.0, 3.0)
    rows = np.arange(B)
    i_bar = q[:, rows, a].argmin(axis=0)
    z = q[i_bar, rows, a] + noise * sigma[i_bar, rows, a]
    want = reward + 0.9 * (1 - term) * (z - alpha * logp[rows, a])
    np.testing.assert_allclose(y_z, want, rtol=1e-5, atol=1e-5)
    assert len(set(a.tolist())) > 1 and len(set(i_bar.tolist())) == 2  # both branches seen


def test_the_critic_reads_the_action_taken_and_the_actor_the_exact_expectation():
    algo = _algo(gamma=0.9)
    state, batch = algo.init(jax.random.PRNGKey(0)), _batch(1)
    q_a, sigma_a, *_ = algo.critic_values(state, state.critic, batch, jax.random.PRNGKey(1))
    (q, sigma), _ = algo.tables(state.critic, batch.obs)
    index = np.asarray(batch.action[:, 0]).astype(int)
    np.testing.assert_allclose(q_a, np.asarray(q)[:, np.arange(B), index], rtol=1e-6)
    np.testing.assert_allclose(sigma_a, np.asarray(sigma)[:, np.arange(B), index], rtol=1e-6)
    # (D3): J = E_s sum_a pi(a|s) [alpha log pi(a|s) - min_i Q_i(s, a)], and (D4)
    (_, _, log_alpha, _), m = algo._actor_update(state, state.critic, batch.obs,
                                                 jax.random.PRNGKey(2))
    logp = np.asarray(algo.log_policy(state.actor, batch.obs), np.float64)
    alpha = float(np.exp(state.log_alpha))
    p = np.exp(logp)
    want = np.mean((p * (alpha * logp - np.asarray(q).min(axis=0))).sum(-1))
    assert float(m["actor_loss"]) == pytest.approx(want, rel=1e-5)
    entropy = np.mean(-(p * logp).sum(-1))
    assert float(m["entropy"]) == pytest.approx(entropy, rel=1e-5)
    # Adam's first step moves log alpha by lr against the sign of E[H] - H_bar
    step = float(log_alpha - state.log_alpha)
    assert step == pytest.approx(-3e-4 * np.sign(entropy - algo.target_entropy), rel=1e-3)
    # the risk-averse actor ranks actions by Q - lambda sigma
    risky = _algo(gamma=0.9, risk_lambda=1.0)
    _, m_risk = risky._actor_update(state, state.critic, batch.obs, jax.random.PRNGKey(2))
    q_risk = (np.asarray(q) - np.asarray(sigma)).min(axis=0)
    assert float(m_risk["actor_loss"]) == pytest.approx(
        np.mean((p * (alpha * logp - q_risk)).sum(-1)), rel=1e-5)


def test_discrete_sac_targets_the_exact_soft_value_of_the_current_policy():
    algo = _algo("sac", gamma=0.9)
    state, batch = algo.init(jax.random.PRNGKey(0)), _batch(2)
    q_a, y, _ = algo.critic_values(state, state.critic, batch, None, jax.random.PRNGKey(1))
    from dsact.algos.discrete import head_outputs
    q_next = np.asarray(head_outputs(state.critic_target, batch.next_obs, "gelu")[0])
    logp = np.asarray(algo.log_policy(state.actor, batch.next_obs), np.float64)
    alpha = float(np.exp(state.log_alpha))
    soft = (np.exp(logp) * (q_next.min(axis=0) - alpha * logp)).sum(-1)
    want = np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated)) * soft
    np.testing.assert_allclose(y, want, rtol=1e-5, atol=1e-5)
    q = np.asarray(head_outputs(state.critic, batch.obs, "gelu")[0])
    np.testing.assert_allclose(q_a, q[:, np.arange(B), np.asarray(batch.action[:, 0]).astype(int)],
                               rtol=1e-6)


def test_pick_reads_each_rows_action():
    table = jnp.arange(2 * 3 * 4, dtype=jnp.float32).reshape(2, 3, 4)
    np.testing.assert_array_equal(pick(table, jnp.array([0, 3, 1])),
                                  [[0, 7, 9], [12, 19, 21]])


def test_host_acting_draws_from_the_policy_by_its_cdf():
    logits = np.log(np.array([[0.2, 0.5, 0.3]]))
    # Phi(z) below 0.2 -> 0, in [0.2, 0.7) -> 1, above -> 2 (Phi(-1) = 0.159, Phi(0) = 0.5,
    # Phi(0.6) = 0.726)
    for z, want in ((-1.0, 0), (0.0, 1), (0.6, 2)):
        assert categorical_index(logits, np.array([[z]])).item() == want
    rng = np.random.default_rng(0)
    draws = categorical_index(np.repeat(logits, 20_000, 0), rng.standard_normal((20_000, 1)))
    freq = np.bincount(draws[:, 0].astype(int), minlength=3) / 20_000
    np.testing.assert_allclose(freq, [0.2, 0.5, 0.3], atol=0.015)
    algo = _algo()
    state = algo.init(jax.random.PRNGKey(0))
    obs = np.random.default_rng(1).normal(size=(64, OBS)).astype(np.float32)
    acts = algo.host_act(jax.device_get(state.actor), obs, np.random.default_rng(2))
    assert acts.shape == (64, 1) and set(np.unique(acts)) <= {0.0, 1.0, 2.0}
    greedy = np.asarray(algo.make_act_fn(True)(state.actor, obs, jax.random.PRNGKey(0), 1))
    np.testing.assert_array_equal(greedy[:, 0], np.argmax(
        np.asarray(algo.log_policy(state.actor, jnp.asarray(obs))), axis=-1))


def test_the_warm_up_draws_every_index_equally():
    u = UniformPolicy(np.array([0.0]), np.array([2.0]), np.random.default_rng(0), discrete=True)
    draws = u.draw(30_000)[:, 0]
    assert set(np.unique(draws)) == {0.0, 1.0, 2.0}
    np.testing.assert_allclose(np.bincount(draws.astype(int)) / 30_000, [1 / 3] * 3, atol=0.015)


def test_continuous_only_settings_are_refused_in_one_line(tmp_path):
    for settings, words in [(dict(algo="td3"), "td3 acts in a continuous action box"),
                            (dict(algo="ppo"), "ppo acts in a continuous action box"),
                            (dict(algo="rac-sac"), "rac-sac acts in a continuous action box"),
                            (dict(caps_temporal=0.1), "caps_temporal / caps_spatial"),
                            (dict(actor_norm="batchrenorm"), "actor_norm batchrenorm")]:
        with pytest.raises(ConfigError, match=words) as err:
            make_trainer(build_config(env_id="CartPole-v1", progress=False, **settings),
                    tmp_path / "run")
        assert "\n" not in str(err.value)
        assert not (tmp_path / "run").exists()  # refused before the run directory is claimed


HP = dict(env_id="CartPole-v1", seed=3, hidden_sizes=[32, 32], batch_size=32, warmup=100,
          eval_every=40, eval_episodes=2, checkpoint_every=40, progress=False,
          tensorboard=False, samples_per_iteration=1, protocol="sample-efficient")


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    run = tmp_path_factory.mktemp("straight") / "run"
    t = Trainer(build_config(iterations=120, **HP), run)
    t.run(120)
    t.close()
    return run


def test_a_discrete_run_resumes_exactly_and_its_policy_files_act_alike(tmp_path, straight):
    run = tmp_path / "run"
    t = Trainer(build_config(iterations=120, **HP), run)
    t.run(120, callback=lambda info: info["iteration"] < 50)
    t.close()
    assert [p.name for p in list_checkpoints(run)] == ["ckpt_000000040.msgpack"]
    resumed = resume_run(run)
    resumed.run(120)
    resumed.close()
    assert progress_rows(run / "progress.csv") == progress_rows(straight / "progress.csv")

    from dsact.policy.export import export_npz, export_onnx, load_any
    policy = load_any(straight)
    obs = np.random.default_rng(0).normal(size=(200, 4)).astype(np.float32)
    actions = policy(obs)
    assert actions.dtype == np.int64 and actions.shape == (200,)
    assert 0 < actions.sum() < 200  # both actions occur on these observations
    npz = load_any(export_npz(policy, tmp_path / "p.npz"))
    np.testing.assert_array_equal(npz(obs), actions)
    assert npz(obs[0]) == actions[0]
    probs = npz.probabilities(obs)
    np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(probs.argmax(-1), actions)
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")))
    onnx_actions, onnx_probs = session.run(None, {"obs": obs})
    np.testing.assert_array_equal(onnx_actions, actions)
    np.testing.assert_allclose(onnx_probs, probs, atol=1e-5)
    # a categorical file is version 4: an older runtime refuses it instead of misreading it
    assert npz.meta["version"] == 4 and npz.meta["n_actions"] == 2


def test_a_discrete_env_instance_trains_and_evaluates(tmp_path):
    from dsact import evaluate_policy
    model = DSACT(gym.make("Acrobot-v1"), run_dir=tmp_path / "run", seed=1, progress=False,
                  hidden_sizes=(32, 32), batch_size=32, warmup=64, eval_every=10_000,
                  protocol="sample-efficient", tensorboard=False)
    model.learn(total_timesteps=200)
    mean, std = evaluate_policy(model.policy, gym.make("Acrobot-v1"), n_eval_episodes=1)
    assert -500.0 <= mean <= 0.0


def test_every_discrete_task_gives_the_spaces_its_table_row_states():
    pytest.importorskip("minatar")
    from dsact.envs.tasks import DISCRETE_TASKS, TASKS
    assert {"CartPole", "Acrobot", "LunarLander", "MinAtar-Breakout"} <= set(DISCRETE_TASKS)
    for name in DISCRETE_TASKS:
        task = TASKS[name]
        env = make_env(task.env_id)
        spec = env_spec(task.env_id, env.observation_space, env.action_space)
        assert (spec.obs_shape, spec.n_actions) == (task.obs_shape, task.act_dim), name
        obs, _ = env.reset(seed=0)
        obs, *_ = env.step(np.array([0.0], np.float32))
        assert obs.shape == task.obs_shape
        if name.startswith("MinAtar"):  # the grid's booleans as a pixel image, some set
            assert obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 255} and obs.max() == 255
        else:
            assert obs.dtype == np.float32


def test_minatar_trains_through_its_small_encoder_and_its_policy_files_act_alike(tmp_path):
    pytest.importorskip("minatar")
    from dsact.policy.export import export_npz, export_onnx, load_any
    # the fast form (batch renormalisation in the critics, no target networks) on images
    model = DSACT("dsact/MinAtar-Breakout-v1", run_dir=tmp_path / "run", seed=1,
                  progress=False, protocol="fast", hidden_sizes=(32, 32), batch_size=32,
                  warmup=64, eval_every=10_000, tensorboard=False)
    cfg = model.config.algo
    assert (cfg.conv_channels, cfg.conv_kernels, cfg.conv_strides) == ((16,), (3,), (1,))
    assert cfg.critic_norm == "batchrenorm" and not cfg.target_networks
    model.learn(total_timesteps=160)
    env = make_env("dsact/MinAtar-Breakout-v1")
    obs = [env.reset(seed=0)[0]]
    rng = np.random.default_rng(0)
    for _ in range(59):
        o, _, term, trunc, _ = env.step(rng.integers(3))
        obs.append(env.reset()[0] if term or trunc else o)
    obs = np.stack(obs)
    policy = model.policy
    actions = policy(obs)
    assert actions.dtype == np.int64 and actions.shape == (60,)
    npz = load_any(export_npz(policy, tmp_path / "p.npz"))
    assert npz.meta["conv_strides"] == [1]
    np.testing.assert_array_equal(npz(obs), actions)
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(export_onnx(policy, tmp_path / "p.onnx")))
    np.testing.assert_array_equal(session.run(None, {"obs": obs.astype(np.float32)})[0],
                                  actions)


# --- the targets against their definitions, with targets unlike the online networks -----------

def _np_mlp(layers, x, activation="relu"):
    """The MLP written out: affine layers, the activation between them (none after the last)."""
    act = {"relu": lambda h: np.maximum(h, 0.0), "tanh": np.tanh}[activation]
    for i, layer in enumerate(layers):
        x = x @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(layers) - 1:
            x = act(x)
    return x


def _log_softmax(z):
    z = z - z.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def _moved(tree, seed):
    """``tree`` with every leaf shifted by noise: a target network unlike the online one (at
    init they are copies, so a test there cannot tell them apart)."""
    keys = iter(jax.random.split(jax.random.PRNGKey(seed), len(jax.tree_util.tree_leaves(tree))))
    return jax.tree_util.tree_map(lambda x: x + 0.3 * jax.random.normal(next(keys), x.shape), tree)


@pytest.mark.parametrize("name", ["dsac-t", "sac"])
@pytest.mark.parametrize("target_networks", [True, False])
def test_the_discrete_targets_are_their_definitions_on_two_states_and_three_actions(
        name, target_networks):
    """(D1) for both families: y = r + gamma (1 - d) sum_a' pi(a'|s') [min_i Q_i(s', a') -
    alpha log pi(a'|s')], with Q from the target critics (DSAC-T: and pi from the target
    actor; SAC: the current actor) or, without target networks (CrossQ's form), from the
    online critics on s' -- the second half of the joint pass -- and the online actor. DSAC-T's
    critics are per-action Gaussians: Q the first n outputs, sigma softplus of the last n;
    (D2)'s y_z samples a' ~ pi and the critic i_bar = argmin_i Q_i(s', a')."""
    cfg = build_config(algo=name, hidden_sizes=(5,), activation="relu", gamma=0.9,
                       target_networks=target_networks).algo
    algo = registry.make_algorithm(name, cfg, 2, None, None, n_actions=3)
    state = algo.init(jax.random.PRNGKey(0))
    state = state._replace(log_alpha=jnp.asarray(np.log(0.4), jnp.float32),
                           actor=_moved(state.actor, 1), critic=_moved(state.critic, 2))
    if target_networks:
        state = state._replace(critic_target=_moved(state.critic, 3))
        if getattr(state, "actor_target", None) is not None:
            state = state._replace(actor_target=_moved(state.actor, 4))
    obs = np.array([[0.5, -1.0], [2.0, 0.3]], np.float32)
    next_obs = np.array([[-0.7, 1.5], [0.1, -2.0]], np.float32)
    reward, terminated = np.array([1.0, -0.5], np.float32), np.array([0.0, 1.0], np.float32)
    batch = Batch(jnp.asarray(obs), jnp.asarray([[2.0], [0.0]]), jnp.asarray(reward),
                  jnp.asarray(next_obs), jnp.asarray(terminated))
    key = jax.random.PRNGKey(5)
    critics = state.critic_target if target_networks else state.critic
    dsac = name == "dsac-t"
    actor = state.actor_target if (dsac and target_networks) else state.actor
    out = np.stack([_np_mlp(c, next_obs.astype(np.float64)) for c in critics])
    q_next = out[..., :3]
    sigma_next = np.log1p(np.exp(out[..., 3:])) if dsac else None
    logp = _log_softmax(_np_mlp(actor, next_obs.astype(np.float64)))
    alpha, pi = 0.4, np.exp(logp)
    soft = (pi * (q_next.min(axis=0) - alpha * logp)).sum(-1)
    want_y = reward + 0.9 * (1.0 - terminated) * soft
    if dsac:
        _, _, y_q, y_z, _ = algo.critic_values(state, state.critic, batch, key)
        np.testing.assert_allclose(y_q, want_y, rtol=1e-5, atol=1e-5)
        k_act, k_z = jax.random.split(key)
        a = np.asarray(jax.random.categorical(k_act, jnp.asarray(logp, jnp.float32), axis=-1))
        eps = np.clip(np.asarray(jax.random.normal(k_z, (2,))), -cfg.target_sample_clip,
                      cfg.target_sample_clip)
        rows = np.arange(2)
        i_bar = q_next[:, rows, a].argmin(axis=0)
        z = q_next[i_bar, rows, a] + eps * sigma_next[i_bar, rows, a]
        np.testing.assert_allclose(
            y_z, reward + 0.9 * (1.0 - terminated) * (z - alpha * logp[rows, a]),
            rtol=1e-5, atol=1e-5)
    else:
        _, y, _ = algo.critic_values(state, state.critic, batch, None, key)
        np.testing.assert_allclose(y, want_y, rtol=1e-5, atol=1e-5)


def _steps_against_the_gradient(fn, params, stepped) -> list[int]:
    """The gradient of the numpy scalar ``fn(params)`` by central differences (1e-6), and the
    check that Adam's first step (``stepped``, the same tree after it) moved every parameter
    whose gradient is clearly non-zero (> 1e-4) against its sign; returns how many entries of
    each leaf were checked."""
    leaves, tree = jax.tree_util.tree_flatten(params)
    checked = []
    for k, (leaf, after) in enumerate(zip(leaves, jax.tree_util.tree_leaves(stepped))):
        g = np.zeros_like(leaf)
        for idx in np.ndindex(leaf.shape):
            for sign in (1.0, -1.0):
                moved = [x.copy() for x in leaves]
                moved[k][idx] += sign * 1e-6
                g[idx] += sign * fn(jax.tree_util.tree_unflatten(tree, moved)) / 2e-6
        sure = np.abs(g) > 1e-4
        d = np.asarray(after, np.float64) - leaf
        assert np.array_equal(np.sign(d[sure]), -np.sign(g[sure])), k
        checked.append(int(sure.sum()))
    return checked


@pytest.mark.parametrize("name", ["dsac-t", "sac"])
def test_the_discrete_actors_step_follows_the_gradient_of_its_written_out_objective(name):
    """(D3), J(theta) = mean_s sum_a pi_theta(a|s) [alpha log pi_theta(a|s) - min_i Q_i(s, a)]
    with Q from the online critics (never the targets): DSAC-T's from before this step's critic
    update (the authors' order), SAC's after it (SB3's); its gradient by central differences
    of the numpy objective; Adam's first step moves every parameter against the sign of that
    gradient. (D4): log alpha moves against the sign of H(pi) - H_bar."""
    cfg = build_config(algo=name, hidden_sizes=(5,), activation="relu", gamma=0.9,
                       policy_delay=1).algo
    algo = registry.make_algorithm(name, cfg, 2, None, None, n_actions=3)
    state = algo.init(jax.random.PRNGKey(0))
    state = state._replace(log_alpha=jnp.asarray(np.log(0.4), jnp.float32),
                           actor=_moved(state.actor, 1), critic=_moved(state.critic, 2),
                           critic_target=_moved(state.critic, 3))
    obs = np.array([[0.5, -1.0], [2.0, 0.3]], np.float32)
    batch = Batch(jnp.asarray(obs), jnp.asarray([[2.0], [0.0]]), jnp.asarray([1.0, -0.5]),
                  jnp.asarray(obs[::-1]), jnp.zeros(2))
    stepped, metrics = algo.step(state, batch, phase=0)
    seen = state.critic if name == "dsac-t" else stepped.critic
    q = np.stack([_np_mlp(c, obs.astype(np.float64))[..., :3] for c in seen]).min(axis=0)
    alpha = 0.4

    def objective(actor):
        logp = _log_softmax(_np_mlp(actor, obs.astype(np.float64)))
        return np.mean((np.exp(logp) * (alpha * logp - q)).sum(-1)), logp

    actor = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), state.actor)
    want, logp = objective(actor)
    assert float(metrics["actor_loss"]) == pytest.approx(want, rel=1e-5)
    assert all(_steps_against_the_gradient(lambda a: objective(a)[0], actor, stepped.actor))
    entropy = np.mean(-(np.exp(logp) * logp).sum(-1))
    step = float(stepped.log_alpha - state.log_alpha)
    assert np.sign(step) == -np.sign(entropy - algo.target_entropy) and step != 0.0


def test_the_discrete_sac_critics_step_follows_the_gradient_of_its_written_out_loss():
    """Discrete SAC's critic loss, L = sum_i 1/2 mean_b (Q_i(s, a) - y)^2 with y the exact soft
    target (target critics, current actor) written out in numpy: its value (the logged
    critic_loss is L over the n critics), and Adam's first step against the sign of its
    gradient by central differences on every critic parameter."""
    cfg = build_config(algo="sac", hidden_sizes=(5,), activation="relu", gamma=0.9).algo
    algo = registry.make_algorithm("sac", cfg, 2, None, None, n_actions=3)
    state = algo.init(jax.random.PRNGKey(0))
    state = state._replace(log_alpha=jnp.asarray(np.log(0.4), jnp.float32),
                           actor=_moved(state.actor, 1), critic=_moved(state.critic, 2),
                           critic_target=_moved(state.critic, 3))
    obs = np.array([[0.5, -1.0], [2.0, 0.3]])
    next_obs = np.array([[-0.7, 1.5], [0.1, -2.0]])
    action, reward, terminated = np.array([2, 0]), np.array([1.0, -0.5]), np.array([0.0, 1.0])
    batch = Batch(jnp.asarray(obs, jnp.float32), jnp.asarray(action[:, None], jnp.float32),
                  jnp.asarray(reward, jnp.float32), jnp.asarray(next_obs, jnp.float32),
                  jnp.asarray(terminated, jnp.float32))
    logp = _log_softmax(_np_mlp(state.actor, next_obs))
    q_next = np.stack([_np_mlp(c, next_obs) for c in state.critic_target]).min(axis=0)
    y = reward + 0.9 * (1 - terminated) * (np.exp(logp) * (q_next - 0.4 * logp)).sum(-1)

    def loss(critics):
        q = np.stack([_np_mlp(c, obs)[np.arange(2), action] for c in critics])
        return float(np.sum(0.5 * np.mean((q - y) ** 2, axis=-1)))

    critics = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), state.critic)
    stepped, metrics = algo.step(state, batch, phase=0)
    assert float(metrics["critic_loss"]) == pytest.approx(loss(critics) / 2, rel=1e-5)
    assert all(_steps_against_the_gradient(loss, critics, stepped.critic))


def test_the_discrete_dsac_critics_step_follows_eq_8_written_out():
    """DSAC-T's discrete critic, the paper's gradient (eq. (8)) at the actions taken: with
    c_q = -(y_q - Q) / (sigma^2 + eps) and c_s = -((clip(y_z, Q - b, Q + b) - Q)^2 - sigma^2)
    / (sigma^3 + eps) held fixed, the gradient of sum_i omega_i mean_b [c_q Q_i + c_s sigma_i],
    b_i = xi E[sigma_i], omega_i = E[sigma_i^2] + eps_omega (first batch), the targets from the
    target critics and actor (D1)/(D2) with the step's own draws; Adam's first step moves each
    critic parameter against its sign."""
    cfg = build_config(algo="dsac-t", hidden_sizes=(5,), activation="relu", gamma=0.9,
                       critic_loss="paper").algo
    algo = registry.make_algorithm("dsac-t", cfg, 2, None, None, n_actions=3)
    state = algo.init(jax.random.PRNGKey(0))
    state = state._replace(log_alpha=jnp.asarray(np.log(0.4), jnp.float32),
                           actor=_moved(state.actor, 1), critic=_moved(state.critic, 2),
                           critic_target=_moved(state.critic, 3),
                           actor_target=_moved(state.actor, 4))
    obs = np.array([[0.5, -1.0], [2.0, 0.3], [-1.2, 0.4]])
    next_obs = np.array([[-0.7, 1.5], [0.1, -2.0], [0.9, 0.9]])
    action, reward = np.array([2, 0, 1]), np.array([1.0, -0.5, 0.2])
    terminated = np.array([0.0, 1.0, 0.0])
    batch = Batch(jnp.asarray(obs, jnp.float32), jnp.asarray(action[:, None], jnp.float32),
                  jnp.asarray(reward, jnp.float32), jnp.asarray(next_obs, jnp.float32),
                  jnp.asarray(terminated, jnp.float32))
    rows, alpha, softplus = np.arange(3), 0.4, lambda x: np.log1p(np.exp(x))
    # the targets, with the draws the step makes from its key
    _, k_target, _ = jax.random.split(state.key, 3)
    k_act, k_z = jax.random.split(k_target)
    out_next = np.stack([_np_mlp(c, next_obs) for c in state.critic_target])
    q_next, s_next = out_next[..., :3], softplus(out_next[..., 3:])
    logp = _log_softmax(_np_mlp(state.actor_target, next_obs))
    y_q = reward + 0.9 * (1 - terminated) * (np.exp(logp) * (q_next.min(0) - alpha * logp)).sum(-1)
    a2 = np.asarray(jax.random.categorical(k_act, jnp.asarray(logp, jnp.float32), axis=-1))
    eps_z = np.clip(np.asarray(jax.random.normal(k_z, (3,))), -cfg.target_sample_clip,
                    cfg.target_sample_clip)
    i_bar = q_next[:, rows, a2].argmin(0)
    z = q_next[i_bar, rows, a2] + eps_z * s_next[i_bar, rows, a2]
    y_z = reward + 0.9 * (1 - terminated) * (z - alpha * logp[rows, a2])

    def values(critics):
        out = np.stack([_np_mlp(c, obs) for c in critics])
        return out[:, rows, action], softplus(out[..., 3:][:, rows, action])

    critics = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), state.critic)
    q, s = values(critics)
    b = cfg.xi * s.mean(-1, keepdims=True)
    omega = (s**2).mean(-1) + cfg.epsilon_omega
    c_q = -(y_q - q) / (s**2 + cfg.epsilon)
    c_s = -((np.clip(y_z, q - b, q + b) - q) ** 2 - s**2) / (s**3 + cfg.epsilon)

    def surrogate(critics):
        qq, ss = values(critics)
        return float(np.sum(omega * np.mean(c_q * qq + c_s * ss, axis=-1)))

    stepped, _ = algo.step(state, batch, phase=0)
    assert sum(_steps_against_the_gradient(surrogate, critics, stepped.critic)) > 40
