"""The DSAC update against formulas written independently in the test: the temperature's
step (eq. (12) of docs/algorithm.md), the actor's objective and its gradient (eq. (11)), the
targets from the target networks (eqs. (3)-(5)), Polyak averaging and the policy-delay pattern
(eq. (13)).

Each test is one that tools/mutants.py showed was missing: it fails under a named mutant."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dsact import networks as nets
from dsact.algos import DSAC, Batch
from dsact.algos.base import adam
from dsact.config import build_config

OBS, ACT, B = 4, 2, 64
LR_ALPHA = 3e-4


def _algo(**kw):
    return DSAC(build_config(hidden_sizes=(16, 16), **kw).algo, OBS, -np.ones(ACT), np.ones(ACT))


def _batch(seed, term_frac=0.3):
    r = np.random.default_rng(seed)
    return Batch(jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(-1, 1, (B, ACT)), jnp.float32),
                 jnp.asarray(r.normal(size=B), jnp.float32),
                 jnp.asarray(r.normal(size=(B, OBS)), jnp.float32),
                 jnp.asarray(r.uniform(size=B) < term_frac, jnp.float32))


def _with_policy_log_std(state, value):
    """The actor with its log_std outputs pinned to ``value`` (last layer's second half)."""
    last = dict(state.actor[-1])
    last["w"] = last["w"].at[:, ACT:].set(0.0)
    last["b"] = last["b"].at[ACT:].set(value)
    return state._replace(actor=[*state.actor[:-1], last])


def _assert_adam_first_step(grads, new_tree, old_tree, lr=1e-4):
    """Each parameter moved by Adam's first step on its gradient (where the gradient is not
    negligible): the step has the sign of -grad."""
    for g, new, old in zip(*(jax.tree_util.tree_leaves(t) for t in (grads, new_tree, old_tree))):
        g, step = np.asarray(g), np.asarray(new) - np.asarray(old)
        big = np.abs(g) > 1e-4
        np.testing.assert_allclose(step[big], _adam_first_step(g[big], lr), rtol=1e-3, atol=1e-9)


def _adam_first_step(g, lr):
    """Adam's first step from zero moments: -lr * g / (|g| + 1e-8) (bias-corrected)."""
    g = np.asarray(g, np.float64)
    return -lr * g / (np.abs(g) + 1e-8)


def _logp_reference(actor, obs, key, **policy_kw):
    """log pi(a|s) of the reparameterised sample drawn with ``key``, from the tanh-Gaussian
    density written out here (not the library's density function)."""
    mean, log_std = nets.policy_apply(actor, obs, policy_kw["activation"], policy_kw["log_std_min"],
                                      policy_kw["log_std_max"])
    mean, log_std = np.asarray(mean, np.float64), np.asarray(log_std, np.float64)
    eps = np.asarray(jax.random.normal(key, mean.shape), np.float64)
    u = mean + np.exp(log_std) * eps
    gauss = -0.5 * eps**2 - log_std - 0.5 * np.log(2 * np.pi)
    return np.sum(gauss - np.log(1 - np.tanh(u) ** 2 + 1e-30), axis=-1)  # half-range 1


@pytest.mark.slow
@pytest.mark.parametrize("log_std,direction", [(0.5, -1), (-4.0, +1)])
def test_temperature_step_is_the_closed_form(log_std, direction):
    """J(alpha) = E[-alpha (log pi + H_bar)] with H_bar = -dim(A), stepped on log alpha:
    the gradient is g = -E[log pi + H_bar]. A wide policy (entropy above the target) lowers
    alpha; a narrow one raises it."""
    algo = _algo(algo="dsac-t", init_log_alpha=0.3)
    state = _with_policy_log_std(algo.init(jax.random.PRNGKey(0)), log_std)
    obs = _batch(1).obs
    key = jax.random.PRNGKey(5)
    (_, _, log_alpha, _), m = algo._actor_update(state, state.critic, obs, key)
    logp = _logp_reference(state.actor, obs, key, **algo._policy_kw())
    g = -np.mean(logp + (-float(ACT)))
    expected = 0.3 + _adam_first_step(g, LR_ALPHA)
    assert float(log_alpha) == pytest.approx(float(expected), abs=1e-7)
    assert np.sign(float(log_alpha) - 0.3) == direction
    # Adam's first moment after one step is (1 - beta1) g: the gradient's value, not only its sign
    (_, _, _, alpha_opt), _ = algo._actor_update(state, state.critic, obs, key)
    assert float(alpha_opt[0].mu) == pytest.approx(0.1 * g, rel=1e-5)
    assert float(m["alpha"]) == pytest.approx(float(np.exp(expected)), rel=1e-6)
    assert float(m["entropy"]) == pytest.approx(-float(np.mean(logp)), rel=1e-4)


@pytest.mark.slow
def test_actor_objective_and_its_gradient_are_the_papers():
    """J_pi = E[alpha log pi(a|s) - min_i Q_i(s, a)], a ~ pi reparameterised; its value is
    the logged actor_loss and the actor's first Adam step has the sign of -grad J_pi."""
    algo = _algo(algo="dsac-t", init_log_alpha=0.5)
    state = algo.init(jax.random.PRNGKey(2))
    # make the twins disagree, each the smaller on about half the states, so that min, max,
    # critic 1 and critic 2 all give different objectives
    last = dict(state.critic[1][-1])
    last["w"] = last["w"].at[:, 0].multiply(8.0)
    state = state._replace(critic=(state.critic[0], [*state.critic[1][:-1], last]))
    obs, key = _batch(3).obs, jax.random.PRNGKey(9)
    a0 = nets.sample_action(state.actor, obs, key, **algo._policy_kw())[0]
    q_both = np.stack([np.asarray(nets.critic_apply(c, obs, a0)[0]) for c in state.critic])
    assert 0.2 < np.mean(q_both[0] < q_both[1]) < 0.8
    alpha = float(np.exp(0.5))
    center, half = algo.bounds

    def objective(actor):
        mean, log_std = nets.policy_apply(actor, obs, "gelu", -20.0, 0.5)
        eps = jax.random.normal(key, mean.shape)
        u = mean + jnp.exp(log_std) * eps
        a = center + half * jnp.tanh(u)
        logp = jnp.sum(-0.5 * eps**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
                       - jnp.log(1 - jnp.tanh(u) ** 2 + 1e-12), axis=-1)
        q = jnp.stack([nets.critic_apply(c, obs, a)[0] for c in state.critic])
        return jnp.mean(alpha * logp - jnp.minimum(q[0], q[1]))

    (actor, _, _, _), m = algo._actor_update(state, state.critic, obs, key)
    assert float(m["actor_loss"]) == pytest.approx(float(objective(state.actor)), rel=1e-4)
    grads = jax.grad(objective)(state.actor)
    _assert_adam_first_step(grads, actor, state.actor)


def test_targets_come_from_the_target_networks():
    """y_q = r + gamma (1 - d) (min_i Qbar_i(s', a') - alpha log pi(a'|s')), a' from the target
    policy: with a near-deterministic target policy and alpha ~ 0 the reference needs no key."""
    algo = _algo(algo="dsac-t", gamma=0.9, init_log_alpha=-30.0, log_std_min=-20.0)
    state = algo.init(jax.random.PRNGKey(4))
    other = algo.init(jax.random.PRNGKey(11))  # targets that differ from the online networks
    target_actor = _with_policy_log_std(other, -20.0).actor
    state = state._replace(actor_target=target_actor, critic_target=other.critic)
    batch = _batch(5)
    y_q, _ = algo.targets(state, batch, jax.random.PRNGKey(0))
    mean, _ = nets.policy_apply(target_actor, batch.next_obs, "gelu", -20.0, 0.5)
    a_next = np.tanh(np.asarray(mean, np.float64))
    q_bar = np.stack([np.asarray(nets.critic_apply(c, batch.next_obs, jnp.asarray(a_next, jnp.float32))[0])
                      for c in other.critic])
    ref = np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated)) * q_bar.min(axis=0)
    np.testing.assert_allclose(np.asarray(y_q), ref, rtol=1e-4, atol=1e-4)
    online = np.asarray(algo.targets(state._replace(critic_target=state.critic), batch,
                                     jax.random.PRNGKey(0))[0])
    assert np.max(np.abs(online - ref)) > 1e-2  # the test can tell the networks apart


def test_the_entropy_term_of_the_targets_uses_alpha():
    algo = _algo(algo="dsac-t", gamma=0.5)
    q_next = jnp.array([[1.0, 2.0]])
    std_next, logp = jnp.array([[1.0, 1.0]]), jnp.array([0.4, -1.0])
    r, d, noise = jnp.array([0.1, 0.2]), jnp.array([0.0, 0.0]), jnp.zeros(2)
    y_q, y_z = algo.soft_targets(q_next, std_next, logp, r, d, 0.25, noise)
    np.testing.assert_allclose(np.asarray(y_q), [0.1 + 0.5 * (1.0 - 0.1), 0.2 + 0.5 * (2.0 + 0.25)])
    np.testing.assert_allclose(np.asarray(y_z), np.asarray(y_q))  # zero noise: Z = Q


@pytest.mark.slow
def test_polyak_targets_follow_the_updated_networks_only_on_actor_steps():
    algo = _algo(algo="dsac-t", critic_lr=1e-2, actor_lr=1e-2)
    state = algo.init(jax.random.PRNGKey(6))
    other = algo.init(jax.random.PRNGKey(7))  # targets unlike the online networks
    state = state._replace(actor_target=other.actor, critic_target=other.critic)
    new, _ = algo.step(state, _batch(8), phase=0)
    for old_t, online, new_t in ((state.actor_target, new.actor, new.actor_target),
                                 (state.critic_target, new.critic, new.critic_target)):
        for a, b, c in zip(*(jax.tree_util.tree_leaves(x) for x in (old_t, online, new_t))):
            np.testing.assert_allclose(np.asarray(c), 0.995 * np.asarray(a) + 0.005 * np.asarray(b),
                                       rtol=1e-5, atol=1e-7)
    skip, _ = algo.step(new, _batch(9), phase=1)
    for a, b in zip(jax.tree_util.tree_leaves((new.actor_target, new.critic_target)),
                    jax.tree_util.tree_leaves((skip.actor_target, skip.critic_target))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
@pytest.mark.parametrize("use_phase", [False, True])
def test_the_actor_steps_on_updates_0_2_4(use_phase):
    algo = _algo(algo="dsac-t", policy_delay=2)
    state = algo.init(jax.random.PRNGKey(1))
    pattern = []
    for t in range(5):
        before = np.asarray(state.actor[0]["w"]).copy()
        state, _ = algo.step(state, _batch(t), phase=t if use_phase else None)
        pattern.append(not np.array_equal(before, np.asarray(state.actor[0]["w"])))
    assert pattern == [True, False, True, False, True]


def test_initial_temperature_and_adam_are_the_configured_ones():
    state = _algo(algo="dsac-t", init_log_alpha=0.7).init(jax.random.PRNGKey(0))
    assert float(state.log_alpha) == pytest.approx(0.7)
    # Adam (0.9, 0.999): three steps on a quadratic equal optax's reference
    ref, ours = optax.adam(0.1, b1=0.9, b2=0.999), adam(0.1)
    x_ref = x = jnp.array([1.0, -2.0])
    s_ref, s = ref.init(x_ref), ours.init(x)
    for _ in range(3):
        u_ref, s_ref = ref.update(2 * x_ref * jnp.array([1.0, 3.0]), s_ref)
        u, s = ours.update(2 * x * jnp.array([1.0, 3.0]), s)
        x_ref, x = x_ref + u_ref, x + u
    np.testing.assert_allclose(np.asarray(x), np.asarray(x_ref), rtol=1e-7)
    other = optax.adam(0.1, b1=0.5, b2=0.999)
    x_o, s_o = jnp.array([1.0, -2.0]), None
    s_o = other.init(x_o)
    for _ in range(3):
        u_o, s_o = other.update(2 * x_o * jnp.array([1.0, 3.0]), s_o)
        x_o = x_o + u_o
    assert np.max(np.abs(np.asarray(x_o) - np.asarray(x))) > 1e-4  # the betas matter here


@pytest.mark.parametrize("risk", [0.8, -0.5])
def test_the_risk_sensitive_actor_maximises_q_minus_lambda_sigma(risk):
    """With risk_lambda L the actor's objective is E[alpha log pi(a|s) - min_i (Q_i(s, a) - L
    sigma_i(s, a))], each critic's risk measure first, then the twin minimum; its gradient
    flows through sigma too."""
    algo = _algo(algo="dsac-t", init_log_alpha=0.5, risk_lambda=risk)
    plain = _algo(algo="dsac-t", init_log_alpha=0.5)
    state = algo.init(jax.random.PRNGKey(2))
    obs, key = _batch(3).obs, jax.random.PRNGKey(9)
    alpha = float(np.exp(0.5))

    def objective(actor, lam):
        a, logp = nets.sample_action(actor, obs, key, **algo._policy_kw())
        outs = [nets.critic_apply(c, obs, a) for c in state.critic]
        risk_q = jnp.stack([q - lam * sigma for q, sigma in outs])
        return jnp.mean(alpha * logp - jnp.minimum(risk_q[0], risk_q[1]))

    (actor, _, _, _), m = algo._actor_update(state, state.critic, obs, key)
    assert float(m["actor_loss"]) == pytest.approx(float(objective(state.actor, risk)), rel=1e-5)
    (_, _, _, _), m0 = plain._actor_update(state, state.critic, obs, key)
    assert float(m0["actor_loss"]) == pytest.approx(float(objective(state.actor, 0.0)), rel=1e-5)
    assert abs(float(m["actor_loss"]) - float(m0["actor_loss"])) > 1e-3  # sigma matters
    grads = jax.grad(objective)(state.actor, risk)
    _assert_adam_first_step(grads, actor, state.actor)


def test_cvar_lambda_is_the_gaussian_lower_tail_mean():
    from dsact.algos.dsac import cvar_lambda
    rng = np.random.default_rng(0)
    z = np.sort(rng.standard_normal(2_000_000))
    for beta in (0.05, 0.1, 0.5):
        tail = z[: int(beta * z.size)].mean()  # E[Z | Z below its beta-quantile]
        assert -cvar_lambda(beta) == pytest.approx(tail, abs=5e-3)
    assert cvar_lambda(0.1) == pytest.approx(1.7550, abs=1e-4)
    assert cvar_lambda(1.0) == 0.0
    with pytest.raises(ValueError, match="beta"):
        cvar_lambda(0.0)


def test_the_caps_terms_join_the_dsac_actor_loss():
    """lambda_T E||mu(s) - mu(s')|| + lambda_S E||mu(s) - mu(s + n)||, mu = tanh(mean) in
    half-ranges (here 1), n ~ N(0, sigma^2) from the CAPS stream of the actor's key."""
    from dsact.algos.addons import CAPS_EPS, CAPS_STREAM
    caps = _algo(algo="dsac-t", caps_temporal=0.6, caps_spatial=0.3, caps_sigma=0.5)
    plain = _algo(algo="dsac-t")
    state = caps.init(jax.random.PRNGKey(2))
    batch, key = _batch(3), jax.random.PRNGKey(9)
    mu = lambda o: np.asarray(nets.deterministic_action(state.actor, o, **caps._policy_kw()))  # noqa: E731
    dist = lambda a, b: np.mean(np.sqrt(np.sum((a - b) ** 2, -1) + CAPS_EPS))  # noqa: E731
    noisy = batch.obs + 0.5 * jax.random.normal(jax.random.fold_in(key, CAPS_STREAM), batch.obs.shape)
    ref = 0.6 * dist(mu(batch.obs), mu(batch.next_obs)) + 0.3 * dist(mu(batch.obs), mu(noisy))
    loss = lambda a: float(a._actor_update(state, state.critic, batch.obs, key,  # noqa: E731
                                           batch.next_obs)[1]["actor_loss"])
    assert ref > 0.01 and loss(caps) - loss(plain) == pytest.approx(ref, rel=1e-4)
