"""Baselines (SAC, RAC-SAC, TD3, DDPG, PPO, TRPO): losses against hand-computed references,
and a short end-to-end run of each through the shared trainers."""

import csv
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import networks as nets
from dsact import registry
from dsact.algos import Batch
from dsact.algos.onpolicy import (Rollout, conjugate_gradient, gae, gaussian_kl,
                                  line_search)
from dsact.api import load_policy
from dsact.config.resolve import check_for_observations
from dsact.config import ConfigError, build_config
from dsact.training import make_trainer, resume_run

from conftest import progress_rows

OBS, ACT, B = 4, 2, 16
LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 3.0])  # asymmetric bounds


def _make(name, **kw):
    cfg = build_config(algo=name, hidden_sizes=(16, 16), **kw)
    return registry.make_algorithm(name, cfg.algo, OBS, LOW, HIGH)


def _batch(seed=0):
    r = np.random.default_rng(seed)
    return Batch(jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(LOW, HIGH, (B, ACT)), jnp.float32),
                 jnp.asarray(r.normal(size=B), jnp.float32),
                 jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(size=B) < 0.3, jnp.float32))


# --- SAC -----------------------------------------------------------------------------------

def test_sac_target_has_the_twin_minimum_and_the_entropy_bonus():
    algo = _make("sac", gamma=0.9, init_log_alpha=math.log(0.3))
    state = algo.init(jax.random.PRNGKey(0))
    batch, key = _batch(), jax.random.PRNGKey(5)
    y = np.asarray(algo.td_target(state, batch, None, key))
    # by hand: a' ~ pi(.|s') with the same key, min over the two target critics
    a, logp = nets.sample_action(state.actor, batch.next_obs, key, **algo._policy_kw())
    q = np.asarray(nets.q_values(state.critic_target, batch.next_obs, a))
    ref = np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated)) * (
        q.min(axis=0) - 0.3 * np.asarray(logp))
    np.testing.assert_allclose(y, ref, rtol=1e-5, atol=1e-6)
    assert q.shape == (2, B) and not np.allclose(q[0], q[1])


def test_sac_actor_and_alpha_gradients_match_their_formulas():
    algo = _make("sac", init_log_alpha=math.log(0.5), alpha_lr=1e-3)
    state = algo.init(jax.random.PRNGKey(1))
    obs, key = _batch().obs, jax.random.PRNGKey(2)
    new, m = algo._actor_update(state, obs, None, key)
    a, logp = nets.sample_action(state.actor, obs, key, **algo._policy_kw())
    q = nets.q_values(state.critic, obs, a).min(axis=0)
    assert float(m["actor_loss"]) == pytest.approx(float(jnp.mean(0.5 * logp - q)), rel=1e-5)
    assert float(m["entropy"]) == pytest.approx(-float(jnp.mean(logp)), rel=1e-5)
    # Adam's first step moves log_alpha by -lr * sign(grad), grad = -E[log pi + H_bar]
    grad = -float(jnp.mean(logp + (-ACT)))
    assert float(new.log_alpha - state.log_alpha) == pytest.approx(-1e-3 * np.sign(grad), rel=1e-3)


def test_rac_sac_aggregates_mean_minus_beta_std_and_takes_beta_as_input():
    algo = _make("rac-sac", ensemble_size=5)
    state = algo.init(jax.random.PRNGKey(0))
    assert jax.tree_util.tree_leaves(state.critic)[0].shape[0] == 5
    assert state.actor[0]["w"].shape[0] == OBS + 1  # beta is one more input
    q = jnp.array([[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]])
    beta = jnp.array([0.5, 2.0])
    agg = np.asarray(algo.aggregate(q, beta))
    np.testing.assert_allclose(agg, [3.0 - 0.5 * np.std([1, 3, 5]), 2.0], rtol=1e-6)
    s, _ = algo.step(state, _batch())
    assert int(s.step) == 1


# --- TD3 / DDPG ----------------------------------------------------------------------------

def test_td3_target_policy_smoothing_is_clipped_and_inside_the_box():
    algo = _make("td3", target_noise=5.0, target_noise_clip=0.5)  # huge noise: clip binds
    state = algo.init(jax.random.PRNGKey(0))
    obs, key = jnp.asarray(np.random.default_rng(0).normal(size=(4096, OBS)), jnp.float32), \
        jax.random.PRNGKey(3)
    a = np.asarray(algo.target_action(state.actor_target, obs, key))
    mu = np.asarray(nets.deterministic_policy(state.actor_target, obs, algo.bounds, "gelu"))
    half = (HIGH - LOW) / 2
    eps = jnp.clip(5.0 * jax.random.normal(key, mu.shape), -0.5, 0.5) * half
    np.testing.assert_allclose(a, np.clip(mu + np.asarray(eps), LOW, HIGH), rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(a - mu) <= 0.5 * half + 1e-6) and np.all(a >= LOW) and np.all(a <= HIGH)
    assert np.mean(np.abs(np.abs(a - mu) - 0.5 * half) < 1e-5) > 0.5  # mostly at the clip
    ddpg = _make("ddpg")
    np.testing.assert_array_equal(
        np.asarray(ddpg.target_action(state.actor_target, obs, key)), mu)  # no smoothing


def test_td3_target_uses_the_min_of_twin_critics_and_ddpg_one_critic():
    batch, key = _batch(), jax.random.PRNGKey(4)
    for name, n in (("td3", 2), ("ddpg", 1)):
        algo = _make(name, gamma=0.8)
        state = algo.init(jax.random.PRNGKey(0))
        y = np.asarray(algo.td_target(state, batch, key))
        a = algo.target_action(state.actor_target, batch.next_obs, key)
        q = np.asarray(nets.q_values(state.critic_target, batch.next_obs, a))
        assert q.shape[0] == n
        ref = np.asarray(batch.reward) + 0.8 * (1 - np.asarray(batch.terminated)) * q.min(0)
        np.testing.assert_allclose(y, ref, rtol=1e-5, atol=1e-6)


def test_td3_exploration_noise_has_the_stated_scale_and_policy_delay():
    algo = _make("td3", exploration_noise=0.1)
    state = algo.init(jax.random.PRNGKey(0))
    obs = np.zeros((20000, OBS), np.float32)
    det = np.asarray(algo.make_act_fn(True)(state.actor, obs, jax.random.PRNGKey(0), 0))
    sto = np.asarray(algo.make_act_fn(False)(state.actor, obs, jax.random.PRNGKey(0), 1))
    half = (HIGH - LOW) / 2
    inside = (sto > LOW + 1e-6) & (sto < HIGH - 1e-6)
    std = np.array([np.std((sto - det)[inside[:, j], j]) for j in range(ACT)])
    np.testing.assert_allclose(std, 0.1 * half, rtol=0.05)
    for _ in range(4):
        state, _ = algo.step(state, _batch())
    assert int(state.step) == 4 and int(state.actor_steps) == 2
    ddpg = _make("ddpg")
    s = ddpg.init(jax.random.PRNGKey(0))
    for _ in range(4):
        s, _ = ddpg.step(s, _batch())
    assert int(s.actor_steps) == 4


# --- PPO / TRPO ----------------------------------------------------------------------------

def test_gae_matches_a_direct_loop_with_termination_and_truncation():
    r = np.random.default_rng(0)
    T, N, g, lam = 7, 3, 0.9, 0.8
    reward, v, v_next = r.normal(size=(T, N)), r.normal(size=(T, N)), r.normal(size=(T, N))
    term = np.zeros((T, N)); done = np.zeros((T, N))
    term[2, 0] = done[2, 0] = 1.0   # terminated: no bootstrap, recursion cut
    done[4, 1] = 1.0                # truncated: bootstrap from V(final obs), recursion cut
    adv, ret = (np.asarray(x) for x in gae(*(jnp.asarray(x, jnp.float32) for x in
                                            (reward, v, v_next, term, done)), g, lam))
    ref = np.zeros((T, N))
    for i in range(N):
        a = 0.0
        for t in reversed(range(T)):
            delta = reward[t, i] + g * (1 - term[t, i]) * v_next[t, i] - v[t, i]
            a = delta + g * lam * (1 - done[t, i]) * a
            ref[t, i] = a
    np.testing.assert_allclose(adv, ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref + v, rtol=1e-5, atol=1e-5)


def test_ppo_clipped_surrogate_against_hand_values():
    algo = _make("ppo", clip_ratio=0.2)
    logp_old = jnp.zeros(4)
    ratio = jnp.array([0.5, 1.1, 1.5, 1.5])
    adv = jnp.array([1.0, 1.0, 1.0, -1.0])
    s = float(algo.clipped_surrogate(jnp.log(ratio), logp_old, adv))
    # min(r A, clip(r) A): 0.5 (unclipped, smaller), 1.1, 1.2 (clipped), -1.5 (unclipped)
    assert s == pytest.approx(np.mean([0.5, 1.1, 1.2, -1.5]), rel=1e-6)
    # gradient is zero where the clip is active and improving
    g = jax.grad(lambda lp: algo.clipped_surrogate(lp, logp_old, adv))(jnp.log(ratio))
    np.testing.assert_allclose(np.asarray(g), [0.5 / 4, 1.1 / 4, 0.0, -1.5 / 4], rtol=1e-6)


def test_conjugate_gradient_solves_a_known_spd_system():
    r = np.random.default_rng(0)
    m = r.normal(size=(6, 6))
    a = jnp.asarray(m @ m.T + 6 * np.eye(6), jnp.float32)
    b = jnp.asarray(r.normal(size=6), jnp.float32)
    x = conjugate_gradient(lambda v: a @ v, b, iters=12)
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(np.asarray(a), np.asarray(b)),
                               rtol=1e-4, atol=1e-5)


def test_line_search_respects_the_kl_bound_and_needs_improvement():
    surrogate = lambda th: jnp.sum(th)            # improves along +1
    kl = lambda th: 0.5 * jnp.sum(th**2)          # KL from theta = 0
    theta, step = jnp.zeros(2), jnp.ones(2)       # full step has KL 1.0
    new, k, got = line_search(surrogate, kl, theta, step, max_kl=0.1, steps=10)
    # 0.5^k * (1, 1): KL = 0.5^(2k) -> first k with KL <= 0.1 is k = 2 (0.0625)
    assert int(k) == 2 and float(got) == pytest.approx(0.0625)
    np.testing.assert_allclose(np.asarray(new), [0.25, 0.25])
    new, k, _ = line_search(surrogate, kl, theta, -step, max_kl=0.1, steps=10)
    assert int(k) == -1 and np.all(np.asarray(new) == 0)  # no improving step: keep theta


def test_trpo_step_keeps_the_mean_kl_within_the_bound():
    algo = _make("trpo", max_kl=0.01)
    state = algo.init(jax.random.PRNGKey(0))
    r = np.random.default_rng(1)
    T, N = 64, 2
    obs = r.normal(size=(T, N, OBS)).astype(np.float32)
    a, u, logp = algo.make_sample_fn()(state.actor, obs.reshape(-1, OBS), jax.random.PRNGKey(1), 0)
    ro = Rollout(obs, np.asarray(u).reshape(T, N, ACT), np.asarray(logp).reshape(T, N),
                 r.normal(size=(T, N)).astype(np.float32), r.normal(size=(T, N, OBS)).astype(np.float32),
                 np.zeros((T, N), np.float32), np.zeros((T, N), np.float32))
    samples = algo.prepare(state, ro)
    new, m = algo.step(state, samples)
    mean0, ls0 = nets.policy_apply(state.actor, samples.obs, **algo._policy_kw())
    mean1, ls1 = nets.policy_apply(new.actor, samples.obs, **algo._policy_kw())
    kl = float(jnp.mean(gaussian_kl(mean0, ls0, mean1, ls1)))
    assert 0 < kl <= 0.01 * 1.001 and float(m["kl"]) == pytest.approx(kl, rel=1e-3)
    assert float(m["actor_loss"]) < 0  # the surrogate improved
    assert int(m["line_search_step"]) >= 0


def test_gaussian_kl_matches_monte_carlo():
    r = np.random.default_rng(0)
    m0, m1 = jnp.array([0.3, -1.0]), jnp.array([0.0, -0.5])
    l0, l1 = jnp.array([-0.2, 0.1]), jnp.array([0.3, -0.4])
    x = np.asarray(m0) + np.exp(np.asarray(l0)) * r.normal(size=(400000, 2))
    logn = lambda x, m, l: -0.5 * ((x - m) / np.exp(l)) ** 2 - l
    mc = np.mean(np.sum(logn(x, np.asarray(m0), np.asarray(l0)) - logn(x, np.asarray(m1), np.asarray(l1)), -1))
    assert float(gaussian_kl(m0, l0, m1, l1)) == pytest.approx(mc, abs=0.01)


# --- end to end ----------------------------------------------------------------------------

@pytest.mark.parametrize("algo,iterations", [("sac", 30), ("rac-sac", 30), ("td3", 30),
                                             ("ddpg", 30), ("ppo", 20), ("trpo", 4)])
def test_each_algorithm_trains_through_the_shared_trainer(tmp_path, tiny_hparams, algo, iterations):
    hp = {**tiny_hparams, "eval_every": iterations // 2}
    if algo in ("ppo", "trpo"):
        hp.update(rollout_steps=200, batch_size=100)
        del hp["warmup"]
    cfg = build_config(env_id="dsact-test/Point-v0", algo=algo, iterations=iterations, seed=3,
                       checkpoint_every=0, **hp)
    t = make_trainer(cfg, tmp_path / "run")
    t.run(iterations)
    t.close()
    assert t.iteration == iterations and len(t.history) == 2
    with open(tmp_path / "run" / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [iterations // 2, iterations]
    assert all(np.isfinite(float(r["actor_loss"])) for r in rows)
    if algo == "ppo":  # 200-step batches, 2 minibatches x 10 epochs = 20 updates per batch
        assert int(rows[-1]["env_steps"]) == 200
    if algo == "trpo":  # one update per 200-step batch
        assert int(rows[-1]["env_steps"]) == 4 * 200
    act, meta = load_policy(tmp_path / "run" / "policy_final.msgpack")
    obs = np.zeros((3, 2), np.float32)
    np.testing.assert_array_equal(act(obs), t.predict(obs))
    assert meta["config"]["run"]["algo"] == algo


def test_on_policy_resume_equals_straight_through(tmp_path, tiny_hparams):
    hp = {**tiny_hparams, "eval_every": 4, "rollout_steps": 100, "batch_size": 50,
          "ppo_epochs": 2}
    del hp["warmup"]
    cfg = build_config(env_id="dsact-test/Point-v0", algo="ppo", iterations=20, seed=1,
                       checkpoint_every=8, **hp)
    straight = make_trainer(cfg, tmp_path / "a")
    straight.run(20)
    straight.close()
    first = make_trainer(build_config(env_id="dsact-test/Point-v0", algo="ppo", iterations=16,
                                 seed=1, checkpoint_every=8, **hp), tmp_path / "b")
    first.run(16)  # stops at 16: a checkpoint at a batch boundary, as in the straight run
    first.close()
    resumed = resume_run(tmp_path / "b", 20)
    resumed.run(20)
    resumed.close()
    assert progress_rows(tmp_path / "a") == progress_rows(tmp_path / "b")


class _ZeroNoise:
    """A stand-in numpy Generator whose normal draws are all zero."""

    def standard_normal(self, shape, dtype=np.float32):
        return np.zeros(shape, dtype)


@pytest.mark.parametrize("name", ["dsac-t", "sac", "rac-sac", "td3", "ddpg"])
def test_host_acting_is_the_same_policy_as_the_jitted_one(name):
    algo = _make(name)
    state = algo.init(jax.random.PRNGKey(0))
    obs = np.random.default_rng(0).normal(size=(64, OBS)).astype(np.float32)
    det = np.asarray(algo.make_act_fn(True)(state.actor, obs, jax.random.PRNGKey(0), 0))
    host = algo.host_act(jax.device_get(state.actor), obs, _ZeroNoise())
    np.testing.assert_allclose(host, det, rtol=1e-5, atol=1e-5)  # noise-free: the mean action
    noisy = algo.host_act(jax.device_get(state.actor), obs, np.random.default_rng(1))
    assert noisy.dtype == np.float32 and np.all(noisy >= LOW) and np.all(noisy <= HIGH)
    assert not np.allclose(noisy, det)


# --- added for the mutation run (tools/mutants.py): each fails under a named mutant ---------

@pytest.mark.parametrize("name", ["dsac-t", "sac"])
def test_host_acting_noise_is_the_clamped_policy_std(name):
    """The host policy's pre-tanh samples have std exp(clip(log_std, min, max)): with the
    log_std head pinned to 3 (above the 0.5 clamp) the std is exp(0.5)."""
    algo = _make(name)
    state = algo.init(jax.random.PRNGKey(0))
    actor = jax.device_get(state.actor)
    last = dict(actor[-1])
    last["w"] = np.array(last["w"]); last["w"][:, ACT:] = 0.0
    last["b"] = np.array(last["b"]); last["b"][ACT:] = 3.0
    actor = [*actor[:-1], last]
    obs = np.zeros((20000, OBS + (1 if name == "rac-sac" else 0)), np.float32)
    a = algo.host_act(actor, obs, np.random.default_rng(0))
    center, half = (HIGH + LOW) / 2, (HIGH - LOW) / 2
    u = np.arctanh(np.clip((a - center) / half, -1 + 1e-6, 1 - 1e-6))
    np.testing.assert_allclose(u.std(axis=0), np.exp(0.5), rtol=0.05)


def test_sac_targets_follow_the_critics_by_polyak_on_actor_steps():
    algo = _make("sac", critic_lr=1e-2)
    state = algo.init(jax.random.PRNGKey(3))
    other = algo.init(jax.random.PRNGKey(4))
    state = state._replace(critic_target=other.critic)
    new, _ = algo.step(state, _batch(), phase=0)
    for t_old, online, t_new in zip(*(jax.tree_util.tree_leaves(x) for x in
                                      (state.critic_target, new.critic, new.critic_target))):
        np.testing.assert_allclose(np.asarray(t_new), 0.995 * np.asarray(t_old)
                                   + 0.005 * np.asarray(online), rtol=1e-5, atol=1e-7)


def test_rac_feeds_beta_to_the_networks():
    algo = _make("rac-sac", ensemble_size=3)
    obs, beta = jnp.zeros((5, OBS)), jnp.linspace(0.0, 1.0, 5)
    np.testing.assert_array_equal(np.asarray(algo.with_beta(obs, beta))[:, -1], np.asarray(beta))


def test_td3_actor_maximises_the_first_critic():
    algo = _make("td3")
    state = algo.init(jax.random.PRNGKey(5))
    obs = _batch().obs
    new, m = algo._actor_update(state, obs)
    a = nets.deterministic_policy(state.actor, obs, algo.bounds, "gelu")
    q1 = nets.q_values(state.critic[:1], obs, a)[0]
    assert float(m["actor_loss"]) == pytest.approx(-float(jnp.mean(q1)), rel=1e-5)
    grads = jax.grad(lambda p: -jnp.mean(nets.q_values(
        state.critic[:1], obs, nets.deterministic_policy(p, obs, algo.bounds, "gelu"))[0]))(state.actor)
    checked = 0
    for g, n, o in zip(*(jax.tree_util.tree_leaves(x) for x in (grads, new.actor, state.actor))):
        g, step = np.asarray(g), np.asarray(n) - np.asarray(o)
        big = np.abs(g) > 1e-4
        np.testing.assert_array_equal(np.sign(step[big]), -np.sign(g[big]))  # descent on -Q1
        checked += int(big.sum())
    assert checked > 100


# --- CAPS smoothness terms (every actor-based algorithm) ------------------------------------

def _caps_by_hand(mu, obs, next_obs, key, half, temporal, spatial, sigma, obs_dim=OBS):
    """lambda_T E||mu(s) - mu(s')|| + lambda_S E||mu(s) - mu(s + n)||, actions in units of
    the half-range, n ~ N(0, sigma^2) from the CAPS stream of the actor step's key."""
    from dsact.algos.addons import CAPS_EPS, CAPS_STREAM
    dist = lambda a, b: np.mean(np.sqrt(np.sum(((a - b) / half) ** 2, -1) + CAPS_EPS))  # noqa: E731
    noise = sigma * np.asarray(jax.random.normal(jax.random.fold_in(key, CAPS_STREAM),
                                                 (obs.shape[0], obs_dim)))
    noisy = np.asarray(obs).copy()
    noisy[:, :obs_dim] += noise
    here = np.asarray(mu(obs))
    return (temporal * dist(here, np.asarray(mu(next_obs)))
            + spatial * dist(here, np.asarray(mu(jnp.asarray(noisy)))))


@pytest.mark.parametrize("name", ["dsac-t", "sac", "td3", "rac-sac"])
def test_caps_adds_the_temporal_and_spatial_terms_to_the_actor_loss(name):
    caps = dict(caps_temporal=0.7, caps_spatial=0.4, caps_sigma=0.3)
    extra = dict(ensemble_size=3) if name == "rac-sac" else {}
    algo, plain = _make(name, **caps, **extra), _make(name, **extra)
    state = algo.init(jax.random.PRNGKey(3))
    batch, key = _batch(), jax.random.PRNGKey(4)
    half = algo.bounds[1]
    if name == "td3":
        mu = lambda o: nets.deterministic_policy(state.actor, o, algo.bounds, "gelu")  # noqa: E731
        loss = lambda a: float(a._actor_update(state, batch.obs, batch.next_obs, key)[1]["actor_loss"])  # noqa: E731
        obs, next_obs = batch.obs, batch.next_obs
    elif name == "dsac-t":
        mu = lambda o: nets.deterministic_action(state.actor, o, **algo._policy_kw())  # noqa: E731
        loss = lambda a: float(a._actor_update(state, state.critic, batch.obs, key,  # noqa: E731
                                               batch.next_obs)[1]["actor_loss"])
        obs, next_obs = batch.obs, batch.next_obs
    else:
        beta = jnp.full((B,), 0.25) if name == "rac-sac" else None
        obs, next_obs = algo.with_beta(batch.obs, beta), algo.with_beta(batch.next_obs, beta)
        mu = lambda o: nets.deterministic_action(state.actor, o, **algo._policy_kw())  # noqa: E731
        loss = lambda a: float(a._actor_update(state, obs, beta, key, next_obs)[1]["actor_loss"])  # noqa: E731
    ref = _caps_by_hand(mu, obs, next_obs, key, half, **{k.removeprefix("caps_"): v
                                                         for k, v in caps.items()})
    assert ref > 0.05
    assert loss(algo) - loss(plain) == pytest.approx(ref, rel=1e-4)
    if name == "rac-sac":  # the noise perturbs the observation, never beta
        assert obs.shape[1] == OBS + 1


def test_caps_off_compiles_nothing_in_and_spatial_needs_flat_observations():
    algo = _make("sac")
    assert algo.smoothness_penalty(None, None, None, None) == 0.0
    with pytest.raises(ConfigError, match="caps_spatial perturbs flat observations"):
        check_for_observations("sac", build_config(algo="sac", caps_spatial=0.1).algo, (96, 96, 3))
    with pytest.raises(ConfigError, match="does not read --caps-sigma"):
        build_config(algo="sac", caps_sigma=0.2)  # without the spatial term
