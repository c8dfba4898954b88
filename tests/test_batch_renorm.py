"""CrossQ's pieces: batch renormalisation in the critics (train and eval mode against the
formulas written out in numpy), running statistics that only the update's formula moves, and
the form without target networks (one forward pass for the current and the next pairs)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import networks as nets
from dsact import registry
from dsact.algos.base import Batch
from dsact.config.resolve import check_for_observations
from dsact.config import ConfigError, build_config

from conftest import assert_policy_round_trips

OBS, ACT, B = 4, 2, 32
LOW, HIGH = -np.ones(ACT), np.ones(ACT)
EPS = nets.RENORM_EPS


def _layer(rng, n):
    return {"in_scale": jnp.asarray(rng.uniform(0.5, 2.0, n), jnp.float32),
            "in_bias": jnp.asarray(rng.normal(size=n), jnp.float32),
            "in_mean": jnp.asarray(rng.normal(size=n), jnp.float32),
            "in_var": jnp.asarray(rng.uniform(0.2, 3.0, n), jnp.float32)}


def _by_hand(x, layer, warm, momentum):
    x = np.asarray(x, np.float64)
    mu, var = np.asarray(layer["in_mean"], np.float64), np.asarray(layer["in_var"], np.float64)
    mu_b, var_b = x.mean(0), x.var(0)
    s_b, s = np.sqrt(var_b + EPS), np.sqrt(var + EPS)
    r = np.clip(s_b / s, 1 / 3, 3) if warm else 1.0
    d = np.clip((mu_b - mu) / s, -5, 5) if warm else 0.0
    y = ((x - mu_b) / s_b * r + d) * np.asarray(layer["in_scale"]) + np.asarray(layer["in_bias"])
    return y, momentum * mu + (1 - momentum) * mu_b, momentum * var + (1 - momentum) * var_b


@pytest.mark.parametrize("warm", [False, True])
def test_train_mode_is_the_renormalisation_formula(warm):
    rng = np.random.default_rng(0)
    layer = _layer(rng, 6)
    # entries whose batch statistics are far from the running ones, so r and d clip
    x = jnp.asarray(rng.normal(size=(B, 6)) * [0.1, 1, 10, 1, 1, 1] + [0, 0, 0, 9, -9, 0.3],
                    jnp.float32)
    mode = nets.RenormTrain(jnp.asarray(10 if warm else 9), 0.9, 10)
    y, running = nets.batch_renorm(x, layer, "in_", mode)
    want, mean, var = _by_hand(x, layer, warm, 0.9)
    np.testing.assert_allclose(y, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(running["in_mean"], mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(running["in_var"], var, rtol=1e-5)
    if warm:  # the case clips: r at 1/3 and 3, d at -5 and 5 somewhere
        s_b, s = np.sqrt(np.var(np.asarray(x), 0) + EPS), np.sqrt(np.asarray(layer["in_var"]) + EPS)
        assert np.any(s_b / s < 1 / 3) and np.any(s_b / s > 3)


def test_eval_mode_normalises_by_the_running_statistics():
    rng = np.random.default_rng(1)
    layer = _layer(rng, 5)
    x = jnp.asarray(rng.normal(size=(3, 5)), jnp.float32)
    y, running = nets.batch_renorm(x, layer, "in_", None)
    want = ((np.asarray(x) - layer["in_mean"]) / np.sqrt(np.asarray(layer["in_var"]) + EPS)
            * layer["in_scale"] + layer["in_bias"])
    np.testing.assert_allclose(y, want, rtol=1e-5, atol=1e-6)
    assert running == {}
    # one row gives the same output alone as in a batch: no batch statistics in eval mode
    np.testing.assert_allclose(nets.batch_renorm(x[:1], layer, "in_", None)[0], y[:1], rtol=1e-6)


def test_r_and_d_are_constants_to_the_gradient():
    rng = np.random.default_rng(2)
    layer = {**_layer(rng, 4), "in_scale": jnp.ones(4), "in_bias": jnp.zeros(4)}
    x = jnp.asarray(rng.normal(size=(B, 4)) * 2.0 + 1.0, jnp.float32)
    c = jnp.asarray(rng.normal(size=(B, 4)), jnp.float32)

    def loss(x, step):
        return jnp.sum(c * nets.batch_renorm(x, layer, "in_", nets.RenormTrain(step, 0.9, 1))[0])

    g_bn, g_brn = jax.grad(loss)(x, jnp.asarray(0)), jax.grad(loss)(x, jnp.asarray(1))
    s_b = np.sqrt(np.var(np.asarray(x), 0) + EPS)
    r = np.clip(s_b / np.sqrt(np.asarray(layer["in_var"]) + EPS), 1 / 3, 3)
    np.testing.assert_allclose(g_brn, np.asarray(g_bn) * r, rtol=1e-4, atol=1e-6)
    # and the running statistics get no gradient at all
    g_stats = jax.grad(lambda lay: jnp.sum(c * nets.batch_renorm(
        x, lay, "in_", nets.RenormTrain(jnp.asarray(1), 0.9, 1))[0]))(layer)
    assert float(jnp.abs(g_stats["in_mean"]).max()) == 0.0
    assert float(jnp.abs(g_stats["in_var"]).max()) == 0.0


def _learner(algo, **kw):
    cfg = build_config(algo=algo, hidden_sizes=(16, 16), critic_norm="batchrenorm",
                       renorm_momentum=0.9, **kw).algo
    return registry.make_algorithm(algo, cfg, OBS, LOW, HIGH)


def _batch(rng):
    return Batch(*(jnp.asarray(x, jnp.float32) for x in (
        rng.normal(size=(B, OBS)) * 3.0 + 1.0, rng.uniform(-1, 1, (B, ACT)), rng.normal(size=B),
        rng.normal(size=(B, OBS)) - 2.0, rng.uniform(size=B) < 0.1)))


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "rac-sac"])
@pytest.mark.parametrize("targets", [True, False])
def test_the_update_moves_the_running_statistics_by_their_formula_only(algo, targets):
    learner = _learner(algo, target_networks=targets)
    state = learner.init(jax.random.PRNGKey(0))
    batch = _batch(np.random.default_rng(3))
    new, _ = learner.step(state, batch, phase=0)
    first = lambda critic: critic[0][0] if isinstance(critic, tuple) else critic[0]  # noqa: E731
    old_layer, new_layer = first(state.critic), first(new.critic)
    obs = np.asarray(batch.obs) if targets else np.concatenate([batch.obs, batch.next_obs])
    mean_obs = np.asarray(old_layer["in_mean"])[..., :OBS] * 0.9 + 0.1 * obs.mean(0)
    np.testing.assert_allclose(np.asarray(new_layer["in_mean"])[..., :OBS],
                               np.broadcast_to(mean_obs, new_layer["in_mean"][..., :OBS].shape),
                               rtol=1e-5, atol=1e-6)
    var_obs = np.asarray(old_layer["in_var"])[..., :OBS] * 0.9 + 0.1 * obs.var(0)
    np.testing.assert_allclose(np.asarray(new_layer["in_var"])[..., :OBS],
                               np.broadcast_to(var_obs, new_layer["in_var"][..., :OBS].shape),
                               rtol=1e-5)
    if targets:  # the action columns (the last ones; RAC's beta sits before them)
        act = np.asarray(batch.action)
        np.testing.assert_allclose(np.asarray(new_layer["in_mean"])[..., -ACT:],
                                   np.broadcast_to(0.1 * act.mean(0),
                                                   new_layer["in_mean"][..., -ACT:].shape),
                                   rtol=1e-5, atol=1e-6)
    assert not np.allclose(new_layer["w"], old_layer["w"])  # and the weights did train
    assert (new.critic_target is None) is (not targets)


def test_without_target_networks_the_joint_pass_equals_separate_passes_for_a_plain_critic():
    cfg = build_config(algo="dsac-t", hidden_sizes=(16, 16), target_networks=False).algo
    learner = registry.make_algorithm("dsac-t", cfg, OBS, LOW, HIGH)
    state = learner.init(jax.random.PRNGKey(0))
    assert state.actor_target is None and state.critic_target is None
    batch = _batch(np.random.default_rng(4))
    key = jax.random.PRNGKey(5)
    q, sigma, y_q, y_z, running = learner.critic_values(state, state.critic, batch, key)
    assert running is None and q.shape == (2, B)
    # by hand: the online actor's next actions, the online critics at the next pairs
    k_act, k_z = jax.random.split(key)
    next_act, next_logp = nets.sample_action(state.actor, batch.next_obs, k_act,
                                             **learner._policy_kw())
    q_next, std_next = nets.critics_apply(state.critic, batch.next_obs, next_act, cfg.activation)
    want_q, want_z = learner.soft_targets(q_next, std_next, next_logp, batch.reward,
                                          batch.terminated, jnp.exp(state.log_alpha),
                                          jax.random.normal(k_z, batch.reward.shape))
    np.testing.assert_allclose(y_q, want_q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(y_z, want_z, rtol=1e-5, atol=1e-5)
    here = nets.critics_apply(state.critic, batch.obs, batch.action, cfg.activation)
    np.testing.assert_allclose(q, here[0], rtol=1e-5, atol=1e-6)
    # the targets carry no gradient into the critic
    g = jax.grad(lambda c: jnp.sum(learner.critic_values(state, c, batch, key)[2]))(state.critic)
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(g))


def test_adam_beta1_reaches_the_actor_and_critic_optimisers_only():
    cfg = build_config(algo="dsac-t", hidden_sizes=(8,), adam_beta1=0.5).algo
    learner = registry.make_algorithm("dsac-t", cfg, OBS, LOW, HIGH)
    state = learner.init(jax.random.PRNGKey(0))
    batch = _batch(np.random.default_rng(6))
    new, _ = learner.step(state, batch, phase=0)
    # Adam's first moment after one step is (1 - b1) g
    grads = jax.grad(lambda c: learner.critic_surrogate(
        *learner.critic_values(state, c, batch, jax.random.split(state.key, 3)[1])[:4],
        *learner.bound_and_weight(*learner.update_sigma_averages(
            state, learner.critic_values(state, state.critic, batch,
                                         jax.random.split(state.key, 3)[1])[1]))))(state.critic)
    mu = new.critic_opt[0].mu
    np.testing.assert_allclose(jax.tree_util.tree_leaves(mu)[0],
                               0.5 * jax.tree_util.tree_leaves(grads)[0], rtol=1e-4, atol=1e-9)
    assert float(new.alpha_opt[0].mu) != 0.0  # the temperature's Adam is its own (b1 0.9)


def test_crossq_pieces_are_refused_where_they_do_not_apply():
    for kw in ({"critic_norm": "batchrenorm"}, {"target_networks": False}):
        with pytest.raises(ConfigError, match="td3/ddpg keep their target networks"):
            build_config(algo="td3", **kw)
        cfg = dataclasses.replace(build_config(algo="td3").algo, **kw)  # past the config's check
        with pytest.raises(ConfigError, match="td3/ddpg keep their target networks"):
            registry.make_algorithm("td3", cfg, OBS, LOW, HIGH)
        # the critics' renormalisation and CrossQ's form take images (the MLP after the
        # encoder is renormalised); the actor's does not (test below)
        check_for_observations("dsac-t", build_config(algo="dsac-t", **kw).algo, (96, 96, 3))
    with pytest.raises(ConfigError, match="renorm_momentum"):
        build_config(algo="dsac-t", renorm_momentum=0.9)  # without batchrenorm: not read


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "td3"])
def test_critic_hidden_sizes_shape_the_critics_only(algo):
    cfg = build_config(algo=algo, hidden_sizes=(8, 8), critic_hidden_sizes=(32, 16)).algo
    state = registry.make_algorithm(algo, cfg, OBS, LOW, HIGH).init(jax.random.PRNGKey(0))
    assert [l["w"].shape[1] for l in state.critic[0]][:-1] == [32, 16]
    assert [l["w"].shape[1] for l in state.actor][:-1] == [8, 8]
    with pytest.raises(ConfigError, match="critic_hidden_sizes must be positive"):
        build_config(algo=algo, critic_hidden_sizes=(0,))


# --- the actor's batch renormalisation (actor_norm batchrenorm, as SBX's CrossQ actor) -------

def _stats_layers(rng, sizes):
    layers = nets.init_mlp(jax.random.PRNGKey(1), sizes, batch_renorm=True)
    for layer in layers:  # running statistics, scales and shifts away from their start
        for key in [k for k in layer if k[:3] in ("in_", "bn_")]:
            n = layer[key].shape[0]
            value = (rng.uniform(0.3, 3.0, n) if key.endswith(("var", "scale"))
                     else rng.normal(size=n))
            layer[key] = jnp.asarray(value, jnp.float32)
    return layers


def test_the_folded_mlp_is_the_eval_mode_network_as_plain_layers():
    rng = np.random.default_rng(7)
    layers = _stats_layers(rng, [OBS, 16, 8, 2 * ACT])
    x = jnp.asarray(rng.normal(size=(B, OBS)) * 2.0, jnp.float32)
    plain = nets.fold_batch_renorm(layers)
    assert all(set(layer) == {"w", "b"} for layer in plain)
    np.testing.assert_allclose(nets.mlp(plain, x, "relu"), nets.mlp(layers, x, "relu"),
                               rtol=1e-5, atol=1e-5)
    # eval mode by hand: each renormalisation is (x - mean) / sqrt(var + eps) * scale + bias
    h = np.asarray(x, np.float64)
    norm = lambda v, lay, p: ((v - np.asarray(lay[p + "mean"])) /  # noqa: E731
                              np.sqrt(np.asarray(lay[p + "var"]) + EPS)
                              * np.asarray(lay[p + "scale"]) + np.asarray(lay[p + "bias"]))
    h = norm(h, layers[0], "in_")
    for layer in layers[:-1]:
        h = norm(np.maximum(h @ np.asarray(layer["w"]) + np.asarray(layer["b"]), 0.0), layer,
                 "bn_")
    h = h @ np.asarray(layers[-1]["w"]) + np.asarray(layers[-1]["b"])
    np.testing.assert_allclose(nets.mlp(plain, x, "relu"), h, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("algo", ["dsac-t", "sac"])
def test_the_actor_learns_in_train_mode_and_acts_by_its_running_statistics(algo):
    cfg = build_config(algo=algo, hidden_sizes=(16, 16), actor_norm="batchrenorm",
                       renorm_momentum=0.9, policy_delay=1).algo
    learner = registry.make_algorithm(algo, cfg, OBS, LOW, HIGH)
    state = learner.init(jax.random.PRNGKey(0))
    assert "bn_mean" not in state.critic[0][0]  # the critics keep their own critic_norm
    batch = _batch(np.random.default_rng(8))
    new, _ = learner.step(state, batch, phase=0)
    old_layer, layer = state.actor[0], new.actor[0]
    # the actor's loss saw the batch's observations: its input statistics moved by the formula
    np.testing.assert_allclose(layer["in_mean"], 0.1 * np.asarray(batch.obs).mean(0),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(layer["in_var"], 0.9 + 0.1 * np.asarray(batch.obs).var(0),
                               rtol=1e-5)
    assert not np.allclose(layer["w"], old_layer["w"])
    # the loss normalised by the batch's statistics (train mode): at the start's running
    # statistics (mean 0, var 1) eval mode gives another mean action
    kw = learner._policy_kw()
    obs = batch.obs
    train = nets.policy_apply(state.actor, obs, cfg.activation, cfg.log_std_min,
                              cfg.log_std_max, renorm=learner.renorm_mode(state, actor=True))
    evaluated = nets.policy_apply(state.actor, obs, cfg.activation, cfg.log_std_min,
                                  cfg.log_std_max)
    assert not np.allclose(train[0], evaluated[0], atol=1e-3)
    # every policy that leaves the state is the plain MLP of the eval-mode actor
    plain = learner.policy_actor(new)
    assert all(set(p) == {"w", "b"} for p in plain)
    np.testing.assert_allclose(nets.deterministic_action(plain, obs, **kw),
                               nets.deterministic_action(new.actor, obs, **kw), atol=1e-5)
    np.testing.assert_allclose(  # and the host's numpy actor reads it as such
        nets.mlp_numpy(jax.device_get(plain), np.asarray(obs), cfg.activation),
        nets.mlp(new.actor, obs, cfg.activation), rtol=1e-5, atol=1e-5)


def test_actor_norm_is_refused_where_it_does_not_apply():
    with pytest.raises(ConfigError, match="td3/ddpg keep their target networks"):
        build_config(algo="td3", actor_norm="batchrenorm")
    cfg = build_config(algo="dsac-t", actor_norm="batchrenorm").algo
    with pytest.raises(ConfigError, match="flat observations only"):
        check_for_observations("dsac-t", cfg, (96, 96, 3))
    with pytest.raises(ConfigError, match="actor_norm.*actor_network is simba"):
        build_config(algo="dsac-t", actor_network="simba", actor_norm="batchrenorm")
    with pytest.raises(ConfigError, match="renorm_momentum.*neither critic_norm nor actor_norm"):
        build_config(algo="sac", renorm_momentum=0.9)
    build_config(algo="sac", actor_norm="batchrenorm", renorm_momentum=0.9)  # now read
    with pytest.raises(ConfigError, match="actor_norm"):
        build_config(algo="dsac-t", actor_norm="layernorm")


def test_a_renormalised_actor_round_trips_through_save_load_and_export(tmp_path, tiny_hparams):
    from dsact import DSACT

    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run", actor_norm="batchrenorm",
              obs_norm=True, **{**tiny_hparams, "checkpoint_every": 0})
    m.learn(iterations=12)
    state = m._current_state()
    assert not np.allclose(state.actor[0]["in_var"], 1.0)  # the actor's statistics moved
    obs = np.random.default_rng(4).uniform(-1, 1, (30, 2)).astype(np.float32)
    # the definition: the eval-mode actor on the normalised observation
    normed = (obs - np.asarray(state.obs_stats.mean)) / np.sqrt(
        np.asarray(state.obs_stats.var) + 1e-8)
    want = np.asarray(nets.deterministic_action(state.actor, jnp.asarray(normed),
                                                **m._algo._policy_kw()))
    try:
        assert_policy_round_trips(m, obs, want, tmp_path)
    finally:
        m.close()
