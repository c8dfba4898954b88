"""The critic surrogate's gradient equals the paper's closed form (eq. (8) of docs/algorithm.md),
and the authors' code's formulas for the `official` variants, on random inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact.algos import DSAC
from dsact.config import build_config

from conftest import with_eq8

N, B = 2, 64


def _inputs(seed=0):
    r = np.random.default_rng(seed)
    q = r.normal(0, 5, (N, B))
    sigma = r.uniform(0.05, 4.0, (N, B))
    y_q = q.mean(axis=0) + r.normal(0, 3, B)  # targets are per sample, shared by critics
    y_z = y_q + r.normal(0, 8, B)  # far enough that some samples are clipped
    m = r.uniform(0.5, 3.0, N)  # moving average of E[sigma]
    m2 = m**2 + r.uniform(0.1, 1.0, N)  # moving average of E[sigma^2]
    return q, sigma, y_q, y_z, m, m2


def _algo(**kw):
    cfg = with_eq8(build_config(**kw).algo, kw)
    return DSAC(cfg, 3, [-1.0], [1.0])


@pytest.fixture(autouse=True)
def _float64():
    # The comparison is of formulas, not of float32 rounding: run it in float64.
    with jax.enable_x64(True):
        yield


def _autodiff(algo, q, sigma, y_q, y_z, m, m2):
    b, w = algo.bound_and_weight(jnp.asarray(m), jnp.asarray(m2))
    f = lambda q_, s_: algo.critic_surrogate(q_, s_, jnp.asarray(y_q), jnp.asarray(y_z), b, w)
    gq, gs = jax.grad(f, argnums=(0, 1))(jnp.asarray(q), jnp.asarray(sigma))
    return np.asarray(gq, np.float64), np.asarray(gs, np.float64)


def _paper_closed_form(q, sigma, y_mean, y_z, b, weight, eps):
    """eq. (8) of docs/algorithm.md, written from the paper: d/dQ_i and d/dsigma_i of the
    expectation (batch mean) for each critic i."""
    b, weight = b[:, None], weight[:, None]
    clipped = np.clip(y_z, q - b, q + b)
    gq = weight * (-(y_mean - q) / (sigma**2 + eps)) / B
    gs = weight * (-((clipped - q) ** 2 - sigma**2) / (sigma**3 + eps)) / B
    return gq, gs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_gradient_matches_closed_form(seed):
    q, sigma, y_q, y_z, m, m2 = _inputs(seed)
    algo = _algo(algo="dsac-t")
    gq, gs = _autodiff(algo, q, sigma, y_q, y_z, m, m2)
    # Paper: b_i = xi * m_i, omega_i = E[sigma^2] average, eps = eps_omega = 0.1.
    eq, es = _paper_closed_form(q, sigma, y_q, y_z, 3.0 * m, m2 + 0.1, 0.1)
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)
    # The test data really exercises the clipping bound on both sides.
    assert np.any(y_z > q + 3 * m[:, None]) and np.any(y_z < q - 3 * m[:, None])


def test_official_gradient_uses_squared_mean_std_as_weight():
    q, sigma, y_q, y_z, m, m2 = _inputs(3)
    gq, gs = _autodiff(_algo(critic_loss="official"), q, sigma, y_q, y_z, m, m2)
    # Authors' code: (mean_std^2 + 0.1) * mean(-(y_q - q)/(std^2 + 0.1) * q
    #                 - ((q - bound)^2 - std^2)/(std^3 + 0.1) * std), bound clipped at 3*mean_std
    w = (m**2 + 0.1)[:, None]
    bound = q + np.clip(y_z - q, -3 * m[:, None], 3 * m[:, None])
    eq = w * (-(y_q - q) / (sigma**2 + 0.1)) / B
    es = w * (-((q - bound) ** 2 - sigma**2) / (sigma**3 + 0.1)) / B
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)


def _huber(x, delta):
    a = np.abs(x)
    return np.where(a < delta, 0.5 * x**2, delta * (a - 0.5 * delta))


def test_official_2025_gradient_matches_its_huber_formula():
    q, sigma, y_q, y_z, m, m2 = _inputs(4)
    y_q = q.mean(axis=0) + np.random.default_rng(9).normal(0, 60, B)  # some TD errors beyond delta = 50
    gq, gs = _autodiff(_algo(critic_loss="official-2025"), q, sigma, y_q, y_z, m, m2)
    # 2025 code: mean(ratio * (huber(q, y_q) + std * (std_d^2 - huber(q_d, bound)) / (std_d + 0.1)))
    # ratio = clamp(mean_std^2 / (std_d^2 + 0.1), 0.1, 10)
    ratio = np.clip(m[:, None] ** 2 / (sigma**2 + 0.1), 0.1, 10)
    bound = q + np.clip(y_z - q, -3 * m[:, None], 3 * m[:, None])
    eq = ratio * np.clip(q - y_q, -50, 50) / B
    es = ratio * (sigma**2 - _huber(q - bound, 50)) / (sigma + 0.1) / B
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)
    assert np.any(np.abs(q - y_q) > 50)


def test_without_expected_value_substitution_mean_term_uses_y_z():
    q, sigma, y_q, y_z, m, m2 = _inputs(5)
    gq, gs = _autodiff(_algo(algo="dsac-t-no-evs"), q, sigma, y_q, y_z, m, m2)
    eq, es = _paper_closed_form(q, sigma, y_z, y_z, 3.0 * m, m2 + 0.1, 0.1)
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)
    with_evs, _ = _autodiff(_algo(algo="dsac-t"), q, sigma, y_q, y_z, m, m2)
    assert not np.allclose(gq, with_evs)


def test_without_variance_adjustment_fixed_bound_and_no_weight():
    q, sigma, y_q, y_z, m, m2 = _inputs(6)
    y_z = y_q + np.random.default_rng(1).normal(0, 30, B)  # beyond b = 20 sometimes
    gq, gs = _autodiff(_algo(algo="dsac-t-no-va"), q, sigma, y_q, y_z, m, m2)
    # DSACv1 (eq. (8) without the adjustment): b = 20, no omega, plain 1/sigma^2 and 1/sigma^3 denominators.
    eq, es = _paper_closed_form(q, sigma, y_q, y_z, np.full(N, 20.0), np.ones(N), 0.0)
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)
    assert np.any(np.abs(y_z - q) > 20)


def test_dsacv1_is_eq_clipped_gradient():
    q, sigma, y_q, y_z, m, m2 = _inputs(7)
    algo = _algo(algo="dsacv1")
    assert algo.n_critics == 1
    q, sigma, m, m2 = q[:1], sigma[:1], m[:1], m2[:1]
    gq, gs = _autodiff(algo, q, sigma, y_q, y_z, m, m2)
    eq, es = _paper_closed_form(q, sigma, y_z, y_z, np.full(1, 20.0), np.ones(1), 0.0)
    np.testing.assert_allclose(gq, eq, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(gs, es, rtol=1e-10, atol=1e-14)


@pytest.mark.slow
def test_gradient_reaches_network_parameters_through_q_and_sigma():
    """The parameter gradient of the surrogate is the paper's closed form chained through
    the networks: grad_theta = sum_i dJ/dQ_i dQ_i/dtheta + dJ/dsigma_i dsigma_i/dtheta, with
    dJ/dQ and dJ/dsigma written from the paper (not from the surrogate)."""
    from dsact import networks as nets

    algo = _algo(algo="dsac-t", hidden_sizes=(16, 16))
    state = algo.init(jax.random.PRNGKey(0))
    r = np.random.default_rng(0)
    obs, act = jnp.asarray(r.normal(size=(B, 3))), jnp.asarray(r.uniform(-1, 1, (B, 1)))
    critic = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), state.critic)
    q, s = (np.asarray(x) for x in nets.critics_apply(critic, obs, act))
    y_q = q.mean(axis=0) + r.normal(0, 0.5, B)
    y_z = y_q + r.normal(0, 3, B)
    b, w = np.array([2.0, 3.0]), np.array([1.5, 0.7])

    def loss(critic):
        q_, s_ = nets.critics_apply(critic, obs, act)
        return algo.critic_surrogate(q_, s_, jnp.asarray(y_q), jnp.asarray(y_z), jnp.asarray(b),
                                     jnp.asarray(w))

    g_auto = jax.grad(loss)(critic)
    gq, gs = _paper_closed_form(q, s, y_q, y_z, b, w, 0.1)  # the paper's coefficients
    _, vjp = jax.vjp(lambda c: nets.critics_apply(c, obs, act), critic)
    g_paper = vjp((jnp.asarray(gq), jnp.asarray(gs)))[0]
    leaves = list(zip(jax.tree_util.tree_leaves(g_auto), jax.tree_util.tree_leaves(g_paper)))
    assert max(float(jnp.max(jnp.abs(c))) for _, c in leaves) > 1e-3  # a real gradient
    for a, c in leaves:
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-8, atol=1e-12)
