"""The update step: moving averages, targets, policy delay, multi-update calls."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import networks as nets
from dsact.algos import DSAC, Batch
from dsact.config import ConfigError, build_config

from conftest import with_eq8

OBS, ACT, B = 4, 2, 32


def _algo(**kw):
    cfg = with_eq8(build_config(hidden_sizes=(16, 16), **kw).algo, kw)
    return DSAC(cfg, OBS, -np.ones(ACT), np.ones(ACT))


def _batch(seed, terminated=None):
    r = np.random.default_rng(seed)
    term = r.uniform(size=B) < 0.2 if terminated is None else terminated
    return Batch(jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(-1, 1, (B, ACT)), jnp.float32),
                 jnp.asarray(r.normal(size=B), jnp.float32),
                 jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(term, jnp.float32))


@pytest.mark.slow
def test_moving_averages_follow_recurrence_per_critic_from_first_batch():
    algo = _algo(algo="dsac-t")
    state = algo.init(jax.random.PRNGKey(0))
    tau, xi = 0.005, 3.0
    m_ref = m2_ref = None
    for t in range(5):
        batch = _batch(t)
        _, sigma = nets.critics_apply(state.critic, batch.obs, batch.action)
        sigma = np.asarray(sigma, np.float64)
        mean, sq = sigma.mean(axis=1), (sigma**2).mean(axis=1)
        if t == 0:
            m_ref, m2_ref = mean, sq  # initialised from the first batch, not from zero
        else:
            m_ref = tau * mean + (1 - tau) * m_ref
            m2_ref = tau * sq + (1 - tau) * m2_ref
        state, metrics = algo.step(state, batch)
        np.testing.assert_allclose(np.asarray(state.sigma_mean), m_ref, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(state.sigma_sq_mean), m2_ref, rtol=1e-5)
        for i in range(2):  # b = xi * m and omega = E[sigma^2] average + eps_omega, per critic
            assert metrics[f"b_{i + 1}"] == pytest.approx(xi * m_ref[i], rel=1e-5)
            assert metrics[f"omega_{i + 1}"] == pytest.approx(m2_ref[i] + 0.1, rel=1e-5)
    assert not np.allclose(m_ref[0], m_ref[1])  # two critics, two averages


def test_twin_minimum_is_per_sample_and_y_z_uses_the_same_critic():
    algo = _algo(algo="dsac-t", gamma=0.9)
    q_next = jnp.array([[1.0, 5.0, -2.0], [3.0, 4.0, 0.0]])
    std_next = jnp.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]])
    logp = jnp.array([0.5, -0.5, 0.0])
    reward, term = jnp.array([1.0, 2.0, 3.0]), jnp.zeros(3)
    noise = jnp.array([1.0, 1.0, 1.0])
    y_q, y_z = algo.soft_targets(q_next, std_next, logp, reward, term, 0.2, noise)
    chosen = np.array([0, 1, 0])  # argmin per sample
    q_min = np.array([1.0, 4.0, -2.0])
    std_min = np.asarray(std_next)[chosen, np.arange(3)]
    np.testing.assert_allclose(y_q, reward + 0.9 * (q_min - 0.2 * logp), rtol=1e-6)
    np.testing.assert_allclose(y_z - y_q, 0.9 * std_min, rtol=1e-5)


def test_target_samples_are_clipped_at_three_std():
    algo = _algo(algo="dsac-t", gamma=0.5)
    q_next, std_next = jnp.zeros((2, 4)), jnp.full((2, 4), 2.0)
    noise = jnp.array([-10.0, -2.0, 2.5, 7.0])
    y_q, y_z = algo.soft_targets(q_next, std_next, jnp.zeros(4), jnp.zeros(4), jnp.zeros(4), 0.0, noise)
    np.testing.assert_allclose(y_z - y_q, 0.5 * np.array([-6.0, -4.0, 5.0, 6.0]), rtol=1e-6)


def test_terminated_does_not_bootstrap_truncated_does():
    algo = _algo(algo="dsac-t")
    q_next, std_next = jnp.full((2, 2), 10.0), jnp.ones((2, 2))
    reward, logp = jnp.array([1.0, 1.0]), jnp.zeros(2)
    y_q, y_z = algo.soft_targets(q_next, std_next, logp, reward, jnp.array([1.0, 0.0]), 0.5, jnp.ones(2))
    assert float(y_q[0]) == 1.0 and float(y_z[0]) == 1.0  # terminal: the reward alone
    assert float(y_q[1]) == pytest.approx(1.0 + 0.99 * 10.0)  # a time-limit cut bootstraps


@pytest.mark.slow
def test_single_critic_uses_it_alone():
    algo = _algo(algo="dsac-t-no-twin")
    state = algo.init(jax.random.PRNGKey(1))
    assert len(state.critic) == 1
    state, m = algo.step(state, _batch(0))
    assert "q_mean_2" not in m and np.isfinite(float(m["q_mean_1"]))


@pytest.mark.slow
@pytest.mark.parametrize("use_phase", [False, True])
@pytest.mark.parametrize("delay", [2, 3])
def test_policy_delay_counts_actor_alpha_and_target_updates(delay, use_phase):
    # use_phase: the trainer's path, the actor step compiled in or out on the host's count.
    algo = _algo(algo="dsac-t", policy_delay=delay)
    state = algo.init(jax.random.PRNGKey(0))
    k = 4
    changes = {"actor": 0, "log_alpha": 0, "actor_target": 0, "critic_target": 0}
    for t in range(delay * k):
        new, _ = algo.step(state, _batch(t), phase=t if use_phase else None)
        for name in changes:
            before = jax.tree_util.tree_leaves(getattr(state, name))
            after = jax.tree_util.tree_leaves(getattr(new, name))
            changes[name] += int(any(not np.array_equal(a, b) for a, b in zip(before, after)))
        assert not all(np.array_equal(a, b) for a, b in zip(
            jax.tree_util.tree_leaves(state.critic), jax.tree_util.tree_leaves(new.critic)))
        state = new
    assert int(state.step) == delay * k
    assert int(state.actor_steps) == k
    assert changes == {name: k for name in changes}
    if use_phase:  # every phase without the actor step runs one compiled program
        assert sorted(algo._phased) == [(False, False), (False, True)]


@pytest.mark.parametrize("delay,warmup", [(1, 3), (2, 3), (3, 6)])
def test_actor_warmup_holds_the_actor_alpha_and_targets_for_its_first_updates(delay, warmup):
    """actor_warmup: the first ``warmup`` updates are the critics' alone; then the actor steps
    on the delay's multiples, the same on the trainer's path (phase) and the traced one."""
    n = warmup + 2 * delay
    runs = {}
    for use_phase in (False, True):
        algo = _algo(algo="dsac-t", policy_delay=delay, actor_warmup=warmup)
        state = algo.init(jax.random.PRNGKey(0))
        stepped = []
        for t in range(n):
            new, _ = algo.step(state, _batch(t), phase=t if use_phase else None)
            moved = [not all(np.array_equal(a, b) for a, b in zip(
                jax.tree_util.tree_leaves(getattr(state, name)),
                jax.tree_util.tree_leaves(getattr(new, name))))
                for name in ("actor", "log_alpha")]
            assert moved[0] == moved[1]
            stepped.append(moved[0])
            state = new
        runs[use_phase] = state
        assert stepped == [t >= warmup and t % delay == 0 for t in range(n)], (use_phase, stepped)
        assert int(state.actor_steps) == sum(stepped)
    for a, b in zip(*(jax.tree_util.tree_leaves(s) for s in runs.values())):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    algo = _algo(algo="dsac-t", policy_delay=delay, actor_warmup=warmup)
    state = algo.init(jax.random.PRNGKey(0))
    looped, _ = algo.multi_step(state, Batch(*(jnp.stack(x) for x in zip(
        *[_batch(t) for t in range(n)]))))
    for a, b in zip(jax.tree_util.tree_leaves(looped), jax.tree_util.tree_leaves(runs[True])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ConfigError, match="actor_warmup must be >= 0"):
        build_config(actor_warmup=-1)


@pytest.mark.slow
def test_multi_step_equals_single_steps():
    # Both run the same compiled loop body, so they agree bit for bit on CPU.
    algo = _algo(algo="dsac-t")
    s1 = s2 = algo.init(jax.random.PRNGKey(3))
    batches = [_batch(t) for t in range(3)]
    for b in batches:
        s1, _ = algo.step(s1, b)
    stacked = Batch(*(jnp.stack(x) for x in zip(*batches)))
    s2, metrics = algo.multi_step(s2, stacked)
    assert int(s2.step) == 3 and int(s2.actor_steps) == int(s1.actor_steps) == 2
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    s3, _ = algo.multi_step(algo.init(jax.random.PRNGKey(3)), stacked)  # and it is repeatable
    for a, b in zip(jax.tree_util.tree_leaves(s2), jax.tree_util.tree_leaves(s3)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.isfinite(float(metrics["actor_loss"]))


@pytest.mark.slow
@pytest.mark.parametrize("sequential", [False, True])
def test_actor_gradient_uses_the_critics_the_switch_names(sequential):
    # Default (the authors' code): the actor's step sees the critics from before this
    # iteration's critic step; sequential_updates=True: the freshly updated ones.
    algo = _algo(algo="dsac-t", sequential_updates=sequential, critic_lr=1e-2)
    state = algo.init(jax.random.PRNGKey(4))
    batch = _batch(7)
    new, metrics = algo.step(state, batch)
    k_actor = jax.random.split(state.key, 3)[2]  # as _step splits it
    losses = [float(algo._actor_update(state, critic, batch.obs, k_actor)[1]["actor_loss"])
              for critic in (state.critic, new.critic)]
    assert abs(losses[0] - losses[1]) > 1e-3  # the two critics differ enough to tell
    used = losses[1] if sequential else losses[0]
    assert float(metrics["actor_loss"]) == pytest.approx(used, rel=1e-5)
    # Targets always follow the updated networks.
    expected = jax.tree_util.tree_map(lambda t, p: 0.995 * t + 0.005 * p,
                                      state.critic_target, new.critic)
    for a, b in zip(jax.tree_util.tree_leaves(expected),
                    jax.tree_util.tree_leaves(new.critic_target)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_donating_step_gives_the_same_state_and_consumes_the_input():
    algo = _algo(algo="dsac-t")
    plain, _ = algo.step(algo.init(jax.random.PRNGKey(5)), _batch(1))
    given = algo.init(jax.random.PRNGKey(5))
    donated, _ = algo.step(given, _batch(1), donate=True)
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(donated)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree_util.tree_leaves(given)[0].is_deleted()


@pytest.mark.slow
def test_phase_given_step_matches_the_conditional_step():
    algo = _algo(algo="dsac-t")
    s1 = s2 = algo.init(jax.random.PRNGKey(6))
    for t in range(4):
        s1, m1 = algo.step(s1, _batch(t))
        s2, m2 = algo.step(s2, _batch(t), phase=t)
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert np.isnan(float(m2["actor_loss"])) and np.isnan(float(m1["actor_loss"]))  # t=3: off


@pytest.mark.parametrize("algo", ["dsac-t", "sac"])
@pytest.mark.parametrize("scale, scaling, init, expected", [
    (1.0, "follow", 0.0, 0.0),                  # scale 1: nothing changes
    (1.0, "down", 0.5, 0.5),
    (0.01, "follow", 0.0, np.log(0.01)),        # alpha starts at 0.01: the scale-1 balance
    (10.0, "follow", 1.0, 1.0 + np.log(10.0)),  # relative to the user's init_log_alpha
    (0.01, "down", 0.0, np.log(0.01)),          # the default: small scales as follow ...
    (0.01, "down", 1.0, 1.0 + np.log(0.01)),
    (10.0, "down", 1.0, 1.0),                   # ... large ones as fixed
    (0.01, "fixed", 0.0, 0.0),                  # the authors' fixed start
    (10.0, "fixed", 0.0, 0.0),
])
def test_initial_alpha_scales_with_the_reward_scale(algo, scale, scaling, init, expected):
    from dsact.envs import env_spec
    from dsact.registry import algorithm_for_run
    import gymnasium as gym

    cfg = build_config(algo=algo, env_id="Pendulum-v1", reward_scale=scale, init_log_alpha=init,
                       init_alpha_scaling=scaling)
    env = gym.make("Pendulum-v1")
    state = algorithm_for_run(cfg, env_spec("Pendulum-v1", env.observation_space,
                                           env.action_space)).init(jax.random.PRNGKey(0))
    assert float(state.log_alpha) == pytest.approx(expected, abs=1e-6)
    assert cfg.algo.init_log_alpha == init  # the config keeps what the user gave
