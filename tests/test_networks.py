"""Networks: the exact GELU and its derivative; tanh-Gaussian policy: density, finiteness at the
bounds, bounds respected."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import networks as nets


def _density_of_action(a, mean, std, low, high):
    """Change-of-variables reference in float64: p(a) = N(u; mean, std) / |da/du|,
    u = atanh((a - c) / h)."""
    c, h = (high + low) / 2, (high - low) / 2
    y = (a - c) / h
    u = np.arctanh(y)
    gauss = np.exp(-0.5 * ((u - mean) / std) ** 2) / (std * math.sqrt(2 * math.pi))
    return gauss / (h * (1 - y**2))


@pytest.mark.parametrize("mean,log_std,low,high", [(0.3, -0.5, -2.0, 5.0), (-1.2, 0.4, 0.5, 1.5),
                                                   (0.0, 0.0, -1.0, 1.0)])
def test_log_prob_matches_change_of_variables_and_integrates_to_one(mean, log_std, low, high):
    c, h = (high + low) / 2, (high - low) / 2
    # a grid in action space, mapped back to u for the implementation
    y = np.linspace(-1, 1, 200_001)[1:-1]
    a = c + h * y
    u = np.arctanh(y)
    with jax.enable_x64(True):
        logp = np.asarray(nets.tanh_gaussian_log_prob(
            jnp.asarray(u)[:, None], jnp.float64(mean), jnp.float64(log_std), jnp.asarray([h])))
    ref = _density_of_action(a, mean, math.exp(log_std), low, high)
    mask = ref > 1e-12
    np.testing.assert_allclose(np.exp(logp[mask]), ref[mask], rtol=1e-6)
    integral = np.trapezoid(np.exp(logp), a)
    assert integral == pytest.approx(1.0, abs=2e-3)


@pytest.mark.slow
def test_log_prob_is_finite_at_the_bounds():
    u = jnp.array([[-30.0], [-15.0], [0.0], [15.0], [30.0]], jnp.float32)
    logp = nets.tanh_gaussian_log_prob(u, jnp.zeros((5, 1)), jnp.zeros((5, 1)), jnp.ones(1))
    assert np.all(np.isfinite(np.asarray(logp)))
    # and its gradient too
    g = jax.grad(lambda x: jnp.sum(nets.tanh_gaussian_log_prob(x, 0.0, 0.0, jnp.ones(1))))(u)
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.slow
def test_sampled_actions_respect_asymmetric_bounds():
    low, high = np.array([-3.0, 0.0, 10.0], np.float32), np.array([1.0, 0.5, 12.0], np.float32)
    bounds = ((high + low) / 2, (high - low) / 2)
    params = nets.init_mlp(jax.random.PRNGKey(0), [4, 16, 6])
    # a large bias pushes pre-tanh means far out on both sides
    params[-1]["b"] = jnp.array([40.0, -40.0, 0.0, 0.5, 0.5, 0.5])
    obs = jax.random.normal(jax.random.PRNGKey(1), (2000, 4))
    a, logp = nets.sample_action(params, obs, jax.random.PRNGKey(2), bounds, "gelu", -20.0, 0.5)
    a = np.asarray(a)
    assert np.all(a >= low) and np.all(a <= high)
    assert np.all(np.isfinite(np.asarray(logp)))
    det = np.asarray(nets.deterministic_action(params, obs, bounds, "gelu", -20.0, 0.5))
    assert np.all(det >= low) and np.all(det <= high)
    np.testing.assert_allclose(det[:, 0], high[0], rtol=1e-6)  # saturated at the top bound
    np.testing.assert_allclose(det[:, 1], low[1], atol=1e-6)


def test_log_std_is_clamped():
    params = nets.init_mlp(jax.random.PRNGKey(0), [2, 4])
    params[-1]["b"] = jnp.array([0.0, 0.0, 100.0, -100.0])
    _, log_std = nets.policy_apply(params, jnp.zeros((1, 2)), "gelu", -20.0, 0.5)
    np.testing.assert_allclose(np.asarray(log_std)[0], [0.5, -20.0])


def test_critic_sigma_is_the_softplus_of_its_second_output():
    params = nets.init_mlp(jax.random.PRNGKey(0), [5, 16, 2])
    last = dict(params[-1])
    last["b"] = jnp.array([0.0, -3.0])  # raw around -3: softplus and exp differ by ~5%
    params = [*params[:-1], last]
    x = jnp.asarray(np.random.default_rng(0).normal(size=(64, 5)), jnp.float32)
    q, sigma = nets.critic_apply(params, x[:, :3], x[:, 3:])
    raw = np.asarray(nets.mlp(params, x), np.float64)
    np.testing.assert_allclose(np.asarray(q), raw[:, 0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(sigma), np.log1p(np.exp(raw[:, 1])), rtol=1e-5)


def test_initialisation_is_torchs_uniform():
    params = nets.init_mlp(jax.random.PRNGKey(1), [100, 400, 3])
    for layer, fan_in in zip(params, (100, 400)):
        w = np.asarray(layer["w"])
        bound = 1.0 / np.sqrt(fan_in)
        assert np.all(np.abs(w) <= bound) and np.all(np.abs(np.asarray(layer["b"])) <= bound)
        assert w.std() == pytest.approx(bound / np.sqrt(3.0), rel=0.05)  # U(-bound, bound)


@pytest.mark.parametrize("shape", [(1,), (5,), (17, 64), (64, 64), (3, 3, 3, 8), (8, 8, 3, 32)])
def test_initial_draws_are_jax_uniforms_own_numbers(shape):
    """The bucketed draw (a power-of-two vector, cut) gives exactly jax.random.uniform's numbers
    for that shape, so initial networks (and every result after them) are as before; and the
    same under a trace (a jitted init)."""
    key, bound = jax.random.PRNGKey(7), 1.0 / math.sqrt(shape[0])
    want = np.asarray(jax.random.uniform(key, shape, jnp.float32, -bound, bound))
    np.testing.assert_array_equal(np.asarray(nets.uniform_init(key, shape, bound)), want)
    jitted = jax.jit(lambda k: nets.uniform_init(k, shape, bound))(key)
    np.testing.assert_array_equal(np.asarray(jitted), want)
    assert jax.config.jax_threefry_partitionable  # the bucketing path ran, not the fallback


@pytest.mark.slow
def test_gelu_and_its_closed_form_derivative_match_float64_references():
    """The exact GELU x Phi(x) (torch's erf form) and the derivative its custom JVP supplies,
    Phi(x) + x phi(x), against scipy in float64 and against autodiff of jax.nn.gelu's erfc
    form, in float32 over the range a hidden layer sees; also in float64, to 1e-12."""
    from scipy.special import erf
    x64 = np.linspace(-10, 10, 20_001)
    phi = np.exp(-0.5 * x64**2) / math.sqrt(2 * math.pi)
    cdf = 0.5 * (1 + erf(x64 / math.sqrt(2)))
    x = jnp.asarray(x64, jnp.float32)
    value, grad = np.asarray(nets.gelu(x)), np.asarray(jax.vmap(jax.grad(nets.gelu))(x))
    np.testing.assert_allclose(value, x64 * cdf, rtol=1e-6, atol=2e-6)
    np.testing.assert_allclose(grad, cdf + x64 * phi, rtol=1e-6, atol=1e-6)
    autodiff = jax.vmap(jax.grad(lambda v: jax.nn.gelu(v, approximate=False)))(x)
    np.testing.assert_allclose(grad, np.asarray(autodiff), atol=1e-6)
    # forward mode and second use of the rule: jvp of the same function agrees with grad
    _, tangent = jax.jvp(nets.gelu, (x,), (jnp.ones_like(x),))
    np.testing.assert_array_equal(np.asarray(tangent), grad)
    with jax.enable_x64(True):
        g64 = np.asarray(jax.vmap(jax.grad(nets.gelu))(jnp.asarray(x64)))
        np.testing.assert_allclose(np.asarray(nets.gelu(jnp.asarray(x64))), x64 * cdf,
                                   rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(g64, cdf + x64 * phi, rtol=1e-12, atol=1e-14)


def test_layer_norm_normalises_each_row_then_scales_and_shifts():
    rng = np.random.default_rng(0)
    h = rng.normal(3.0, 5.0, (8, 16)).astype(np.float32)
    out = np.asarray(nets.layer_norm(jnp.asarray(h), jnp.ones(16), jnp.zeros(16)))
    np.testing.assert_allclose(out.mean(axis=-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.var(axis=-1), 25.0 / (25.0 + nets.LAYER_NORM_EPS), rtol=2e-2)
    scale, shift = rng.normal(size=16).astype(np.float32), rng.normal(size=16).astype(np.float32)
    ref = (h - h.mean(-1, keepdims=True)) / np.sqrt(h.var(-1, keepdims=True) + 1e-5) * scale + shift
    got = np.asarray(nets.layer_norm(jnp.asarray(h), jnp.asarray(scale), jnp.asarray(shift)))
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)


def test_a_layer_normed_mlp_keeps_the_plain_weights_and_agrees_with_numpy():
    key = jax.random.PRNGKey(3)
    plain, normed = nets.init_mlp(key, [5, 32, 32, 2]), nets.init_mlp(key, [5, 32, 32, 2], True)
    assert [sorted(layer) for layer in plain] == [["b", "w"]] * 3
    assert [sorted(layer) for layer in normed] == [["b", "ln_bias", "ln_scale", "w"]] * 2 + [["b", "w"]]
    for a, b in zip(plain, normed):  # the same draws: switching it on changes nothing else
        np.testing.assert_array_equal(a["w"], b["w"])
        np.testing.assert_array_equal(a["b"], b["b"])
    x = np.random.default_rng(1).normal(size=(64, 5)).astype(np.float32) * 10
    # the first hidden layer's pre-activations, normalised: mean 0 and unit variance per row
    h = nets.layer_norm(jnp.asarray(x) @ normed[0]["w"] + normed[0]["b"],
                        normed[0]["ln_scale"], normed[0]["ln_bias"])
    np.testing.assert_allclose(np.asarray(h).std(axis=-1), 1.0, rtol=1e-3)
    out = np.asarray(nets.mlp(normed, jnp.asarray(x), "relu"))
    assert not np.allclose(out, np.asarray(nets.mlp(plain, jnp.asarray(x), "relu")))
    host = nets.mlp_numpy(jax.tree_util.tree_map(np.asarray, normed), x, "relu")
    np.testing.assert_allclose(host, out, rtol=1e-4, atol=1e-5)


def _one_finite_update(learner, state):
    """One update on a random batch (3 observations, 2 actions); its metrics are finite."""
    from dsact.algos import Batch

    rng = np.random.default_rng(0)
    batch = Batch(*(np.asarray(x, np.float32) for x in (
        rng.normal(size=(32, 3)), rng.uniform(-1, 1, (32, 2)), rng.normal(size=32),
        rng.normal(size=(32, 3)), np.zeros(32))))
    new, metrics = learner.step(state, batch)
    assert all(np.isfinite(v) for v in jax.device_get(metrics).values() if not np.isnan(v))
    return new


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "td3"])
def test_critic_norm_puts_layer_norm_in_the_critics_only_and_the_update_runs(algo):
    from dsact import registry
    from dsact.config import build_config

    cfg = build_config(algo=algo, critic_norm="layernorm", hidden_sizes=(16, 16)).algo
    learner = registry.make_algorithm(algo, cfg, 3, -np.ones(2), np.ones(2))
    state = learner.init(jax.random.PRNGKey(0))
    critics = state.critic if isinstance(state.critic, tuple) else (state.critic,)
    for critic in critics:
        assert "ln_scale" in critic[0] and "ln_scale" not in critic[-1]
    assert all("ln_scale" not in layer for layer in state.actor)
    new = _one_finite_update(learner, state)
    # the scale and shift are trained like the weights
    assert not np.array_equal(new.critic[0][0]["ln_scale"], critics[0][0]["ln_scale"])


# --- SimBa's residual critic (--critic-network simba) --------------------------------------------

def _residual_by_hand(layers, x, act):
    """SimBa's network written out in numpy from its description."""
    def ln(h, scale, bias):
        mean = h.mean(-1, keepdims=True)
        return (h - mean) / np.sqrt(h.var(-1, keepdims=True) + 1e-5) * scale + bias
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), layers)
    h = x @ p[0]["w"] + p[0]["b"]
    for blk in p[1:-2]:
        inner = act(ln(h, blk["ln_scale"], blk["ln_bias"]) @ blk["w1"] + blk["b1"])
        h = h + inner @ blk["w2"] + blk["b2"]
    h = ln(h, p[-2]["ln_scale"], p[-2]["ln_bias"])
    return h @ p[-1]["w"] + p[-1]["b"]


def test_the_residual_network_has_simbas_shapes_and_computes_its_formula():
    layers = nets.init_residual(jax.random.PRNGKey(0), 5, 8, 3, 2)
    assert len(layers) == 1 + 3 + 2 and nets.is_residual(layers)
    assert layers[0]["w"].shape == (5, 8) and layers[-1]["w"].shape == (8, 2)
    for blk in layers[1:4]:
        assert blk["w1"].shape == (8, 32) and blk["w2"].shape == (32, 8)  # 4x inner width
        assert blk["ln_scale"].shape == (8,)
    assert set(layers[-2]) == {"ln_scale", "ln_bias"}
    assert not nets.is_residual(nets.init_mlp(jax.random.PRNGKey(0), [5, 8, 8, 2]))
    # a trained-looking network: non-trivial scales and shifts
    rng = np.random.default_rng(3)
    layers = jax.tree_util.tree_map(lambda a: a + 0.3 * rng.normal(size=a.shape).astype(np.float32),
                                    layers)
    x = rng.normal(size=(16, 5)).astype(np.float32) * 4
    relu = lambda h: np.maximum(h, 0)  # noqa: E731
    np.testing.assert_allclose(np.asarray(nets.mlp(layers, jnp.asarray(x), "relu")),
                               _residual_by_hand(layers, x.astype(np.float64), relu),
                               rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "td3"])
def test_critic_network_simba_builds_the_critics_only_and_the_update_trains_them(algo):
    from dsact import registry
    from dsact.config import build_config

    cfg = build_config(algo=algo, critic_network="simba", critic_width=16, critic_blocks=2,
                       hidden_sizes=(8, 8)).algo
    learner = registry.make_algorithm(algo, cfg, 3, -np.ones(2), np.ones(2))
    state = learner.init(jax.random.PRNGKey(0))
    critics = state.critic if isinstance(state.critic, tuple) else (state.critic,)
    for critic in critics:
        assert nets.is_residual(critic) and critic[0]["w"].shape == (3 + 2, 16)
    assert not nets.is_residual(state.actor) and state.actor[0]["w"].shape == (3, 8)
    new = _one_finite_update(learner, state)
    for k in ("w1", "ln_scale"):  # the blocks' weights and norms are trained
        assert not np.array_equal(new.critic[0][1][k], critics[0][1][k])


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "td3"])
def test_actor_network_simba_builds_the_actor_only_and_the_update_trains_it(algo):
    from dsact import registry
    from dsact.config import build_config

    cfg = build_config(algo=algo, actor_network="simba", actor_width=16, actor_blocks=2,
                       hidden_sizes=(8, 8)).algo
    learner = registry.make_algorithm(algo, cfg, 3, -np.ones(2), np.ones(2))
    state = learner.init(jax.random.PRNGKey(0))
    out = 2 * 2 if algo != "td3" else 2  # tanh-Gaussian: mean and log std per action
    assert nets.is_residual(state.actor) and len(state.actor) == 1 + 2 + 2
    assert state.actor[0]["w"].shape == (3, 16) and state.actor[-1]["w"].shape == (16, out)
    critics = state.critic if isinstance(state.critic, tuple) else (state.critic,)
    assert not any(nets.is_residual(c) for c in critics)
    assert critics[0][0]["w"].shape == (3 + 2, 8)
    # the host's numpy actor is the same network
    obs = np.random.default_rng(2).normal(size=(6, 3)).astype(np.float32)
    actor = jax.device_get(state.actor)
    np.testing.assert_allclose(nets.mlp_numpy(actor, obs, cfg.activation),
                               np.asarray(nets.mlp(state.actor, jnp.asarray(obs), cfg.activation)),
                               atol=1e-5)
    for _ in range(2 if algo == "td3" else 1):  # TD3's actor steps on every second update
        new = _one_finite_update(learner, state)
        state = new
    for k in ("w1", "ln_scale"):  # the blocks' weights and norms are trained
        assert not np.array_equal(new.actor[1][k], actor[1][k])


def test_actor_network_simba_takes_flat_observations_only():
    from dsact.config import ConfigError, build_config
    from dsact.config.resolve import check_for_observations

    cfg = build_config(algo="dsac-t", actor_network="simba").algo
    with pytest.raises(ConfigError, match="actor_network simba takes flat observations"):
        check_for_observations("dsac-t", cfg, (96, 96, 3))
