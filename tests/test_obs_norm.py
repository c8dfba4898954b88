"""Observation normalisation (``obs_norm``): the running statistics against numpy, the update on
the normalised batch, and the statistics folded into every policy that leaves the state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import DSACT
from dsact import registry
from dsact.algos.addons import OBS_NORM_EPS, ObsStats, merge_obs_stats, normalize_obs
from dsact.algos.batch import Batch
from dsact.config.resolve import check_for_observations
from dsact.config import ConfigError, build_config

from conftest import assert_policy_round_trips

OBS, ACT, B = 5, 2, 64
LOW, HIGH = -np.ones(ACT), np.ones(ACT)
#: observation entries of very different scales and offsets, as MuJoCo's are
SCALE = np.array([0.01, 1.0, 10.0, 100.0, 3.0], np.float32)
SHIFT = np.array([5.0, -1.0, 0.0, 300.0, 0.5], np.float32)


def _raw(rng, n):
    return (SHIFT + SCALE * rng.normal(size=(n, OBS))).astype(np.float32)


def _learner(algo="dsac-t", **kw):
    cfg = build_config(algo=algo, hidden_sizes=(32, 32), obs_norm=True, **kw).algo
    return registry.make_algorithm(algo, cfg, OBS, LOW, HIGH)


def _batch(rng):
    return Batch(*(jnp.asarray(x, jnp.float32) for x in (
        _raw(rng, B), rng.uniform(-1, 1, (B, ACT)), rng.normal(size=B), _raw(rng, B),
        rng.uniform(size=B) < 0.1)))


def test_the_statistics_are_the_mean_and_variance_of_every_batch_so_far():
    rng = np.random.default_rng(0)
    stats = ObsStats(jnp.zeros(()), jnp.zeros(OBS), jnp.ones(OBS))
    batches = [_raw(rng, n) for n in (64, 64, 7, 256)]
    for i, b in enumerate(batches):
        stats = merge_obs_stats(stats, jnp.asarray(b))
        seen = np.concatenate(batches[:i + 1]).astype(np.float64)
        assert float(stats.count) == len(seen)
        # within 1e-5 of each entry's standard deviation, plus float32's rounding of its offset
        error = np.abs(np.asarray(stats.mean) - seen.mean(0))
        assert np.all(error <= 1e-5 * SCALE + 1e-6 * np.abs(SHIFT))
        np.testing.assert_allclose(stats.var, seen.var(0), rtol=1e-4)
    x = _raw(rng, 3)
    by_hand = (x - seen.mean(0)) / np.sqrt(seen.var(0) + OBS_NORM_EPS)
    np.testing.assert_allclose(normalize_obs(stats, jnp.asarray(x)), by_hand, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("algo,kw", [("dsac-t", {}), ("sac", {}), ("rac-sac", {"rac_act_beta": 0.6}),
                                     ("td3", {}), ("dsac-t", {"critic_network": "simba",
                                                              "critic_width": 16,
                                                              "critic_blocks": 1}),
                                     ("sac", {"actor_network": "simba", "actor_width": 16,
                                              "actor_blocks": 1})])
def test_the_folded_actor_reads_raw_observations_as_the_actor_reads_normalised_ones(algo, kw):
    learner = _learner(algo, **kw)
    state = learner.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(1)
    state = state._replace(obs_stats=merge_obs_stats(state.obs_stats, jnp.asarray(_raw(rng, 500))))
    raw = _raw(rng, 50)
    folded = learner.policy_actor(state)
    assert jax.tree_util.tree_structure(folded) == jax.tree_util.tree_structure(state.actor)
    key = jax.random.PRNGKey(3)
    want = learner.act(state.actor, normalize_obs(state.obs_stats, jnp.asarray(raw)), key, True)
    # a residual actor's LayerNorms rescale the folded layer's rounding: float32 either way
    atol = 1e-4 if kw.get("actor_network") else 2e-5
    np.testing.assert_allclose(learner.act(folded, jnp.asarray(raw), key, True), want, atol=atol)
    # the host's exploration actions too (same draws)
    got = learner.host_act(jax.device_get(folded), raw, np.random.default_rng(5))
    ref = learner.host_act(jax.device_get(state.actor),
                           np.asarray(normalize_obs(state.obs_stats, jnp.asarray(raw))),
                           np.random.default_rng(5))
    np.testing.assert_allclose(got, ref, atol=atol)
    # and the statistics matter: unfolded, the actor acts otherwise on raw observations
    assert not np.allclose(learner.act(state.actor, jnp.asarray(raw), key, True), want, atol=1e-2)


def test_without_obs_norm_the_state_and_the_policy_are_the_papers():
    cfg = build_config(algo="dsac-t", hidden_sizes=(8,)).algo
    learner = registry.make_algorithm("dsac-t", cfg, OBS, LOW, HIGH)
    state = learner.init(jax.random.PRNGKey(0))
    assert state.obs_stats is None and learner.policy_actor(state) is state.actor


def test_the_update_trains_on_the_batch_normalised_by_the_statistics_that_include_it():
    normed = _learner()
    plain = registry.make_algorithm(
        "dsac-t", build_config(algo="dsac-t", hidden_sizes=(32, 32)).algo, OBS, LOW, HIGH)
    rng = np.random.default_rng(2)
    state = normed.init(jax.random.PRNGKey(0))
    first, second = _batch(rng), _batch(rng)
    state, _ = normed.step(state, first)
    stats = merge_obs_stats(state.obs_stats, second.obs)
    new, metrics = normed.step(state, second, phase=1)
    np.testing.assert_allclose(new.obs_stats.mean, stats.mean, rtol=1e-6)
    np.testing.assert_allclose(new.obs_stats.var, stats.var, rtol=1e-6)
    # the same update as the plain algorithm's on the batch normalised by hand
    by_hand = second._replace(obs=normalize_obs(stats, second.obs),
                              next_obs=normalize_obs(stats, second.next_obs))
    ref, ref_metrics = plain.step(state._replace(obs_stats=None), by_hand, phase=1)
    for a, b in zip(jax.tree_util.tree_leaves(new.critic), jax.tree_util.tree_leaves(ref.critic)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert float(metrics["td_error"]) == pytest.approx(float(ref_metrics["td_error"]), rel=1e-5)
    # a k-step call runs the same normalisation (the loop the trainer uses)
    stacked = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), first, second)
    looped, _ = normed.multi_step(normed.init(jax.random.PRNGKey(0)), stacked)
    np.testing.assert_allclose(looped.obs_stats.var, stats.var, rtol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(looped.critic), jax.tree_util.tree_leaves(new.critic)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_image_observations_refuse_obs_norm():
    cfg = build_config(algo="dsac-t", obs_norm=True).algo
    with pytest.raises(ConfigError, match="obs_norm normalises flat observations"):
        check_for_observations("dsac-t", cfg, (96, 96, 3))


def test_obs_norm_round_trips_through_save_load_and_export(tmp_path, tiny_hparams):
    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run", obs_norm=True,
              **{**tiny_hparams, "checkpoint_every": 0})
    m.learn(iterations=12)
    state = m._current_state()
    assert float(state.obs_stats.count) > 0 and not np.allclose(state.obs_stats.var, 1.0)
    obs = np.random.default_rng(4).uniform(-1, 1, (30, 2)).astype(np.float32)
    key = jax.random.PRNGKey(0)
    # the definition: the trained actor on the normalised observation
    want = np.asarray(m._algo.act(state.actor, normalize_obs(state.obs_stats, jnp.asarray(obs)),
                                  key, True))
    try:
        assert_policy_round_trips(m, obs, want, tmp_path)
    finally:
        m.close()
