import dataclasses
import json
from pathlib import Path

import pytest

from dsact.bench import flops_per_iteration
from dsact.config import ConfigError, build_config, config_from_dict, with_settings


def test_presets_set_the_switches():
    assert build_config(algo="dsacv1").algo.twin_critics is False
    c = build_config(algo="dsacv1", twin_critics=True)  # explicit flags beat the preset
    assert c.algo.twin_critics and not c.algo.expected_value_substitution
    t = build_config(algo="dsac-t").algo
    assert t.expected_value_substitution and t.twin_critics and t.variance_adjustment
    assert not build_config(algo="dsac-t-no-va").algo.variance_adjustment
    d = build_config(algo="ddpg").algo
    assert (d.twin_critics, d.target_policy_smoothing, d.policy_delay) == (False, False, 1)
    t3 = build_config(algo="td3").algo
    assert (t3.twin_critics, t3.target_policy_smoothing, t3.policy_delay, t3.exploration_noise) \
        == (True, True, 2, 0.1)
    assert build_config(algo="rac-sac").algo.ensemble_size == 10
    assert build_config(algo="sac").algo.ensemble_size == 0
    p = build_config(algo="ppo")
    assert (p.run.rollout_steps, p.run.batch_size, p.algo.gae_lambda) == (2000, 2000, 0.95)


def test_paper_defaults_and_per_task_gamma():
    c = build_config()
    assert (c.algo.actor_lr, c.algo.critic_lr, c.algo.alpha_lr, c.algo.tau) == (1e-4, 1e-4, 3e-4, 0.005)
    assert (c.run.samples_per_iteration, c.run.warmup, c.run.batch_size, c.run.buffer_size) == (20, 10_000, 256, 1_000_000)
    assert c.algo.hidden_sizes == (256, 256, 256) and c.algo.activation == "gelu"
    assert build_config(env_id="Hopper-v4").algo.gamma == 0.999
    assert build_config(env_id="Hopper-v5", gamma=0.9).algo.gamma == 0.9
    assert build_config(env_id="Walker2d-v4").algo.gamma == 0.99
    # fast keeps its own discount over the table's (the paper protocol's) 0.999; a flag beats both
    assert build_config(env_id="Hopper-v4", protocol="fast").algo.gamma == 0.99
    assert build_config(env_id="Hopper-v4", protocol="sample-efficient").algo.gamma == 0.999
    assert build_config(env_id="Hopper-v4", protocol="fast", gamma=0.999).algo.gamma == 0.999


def test_every_preset_names_a_protocol_or_task_and_fields_a_config_has():
    """A preset under a misspelt task name, or of a field no config has, would apply nowhere
    and say nothing."""
    from dsact import registry
    from dsact.config import PROTOCOL_OVER_TASK, PROTOCOL_PRESETS, TASK_PRESETS, all_algo_fields
    from dsact.config.presets import layers
    from dsact.config.schema import RunConfig, field_names
    from dsact.envs.tasks import TASKS

    fields = field_names(RunConfig) | set(all_algo_fields())
    assert set(TASK_PRESETS) <= set(TASKS) and set(PROTOCOL_OVER_TASK) <= set(PROTOCOL_PRESETS)
    for values in [*TASK_PRESETS.values(), *PROTOCOL_PRESETS.values(),
                   *(s.preset for s in registry.ALGORITHMS.values())]:
        assert set(values) <= fields, set(values) - fields
    # lowest first: the protocol's, the algorithm's (TD3 keeps its delay), the task's
    (_, proto), (_, algo), (_, task) = layers(registry.get("td3").preset, False, "fast", "Hopper")
    assert proto["policy_delay"] == 3 and algo["policy_delay"] == 2 and task == {}
    assert layers({}, True, "fast", "Hopper")[0][1] == {}  # no protocol for on-policy
    assert layers({}, False, "paper", "Hopper")[2][1] == {"gamma": 0.999}
    assert build_config(algo="td3", protocol="sample-efficient").algo.policy_delay == 2


def test_protocol_presets():
    se = build_config(protocol="sample-efficient")
    assert (se.run.samples_per_iteration, se.run.updates_per_iteration, se.run.warmup) == (1, 1, 256)
    assert (se.algo.critic_lr, se.algo.actor_lr, se.algo.alpha_lr, se.algo.policy_delay) == (
        3e-4, 3e-4, 3e-4, 1)
    assert (se.algo.critic_loss, se.algo.init_log_alpha) == ("paper", 0.0)
    # the rest of DSAC-T is the paper's: the three refinements and their constants
    assert dataclasses.replace(se.algo, critic_lr=1e-4, actor_lr=1e-4, policy_delay=2,
                               critic_loss="official-2025", init_log_alpha=1.0) == \
        build_config().algo
    p = build_config(protocol="paper")
    assert (p.run.samples_per_iteration, p.run.updates_per_iteration, p.run.warmup) == (20, 1, 10_000)
    assert (p.algo.critic_lr, p.algo.actor_lr, p.algo.policy_delay) == (1e-4, 1e-4, 2)
    # the authors' code's critic loss and initial temperature (DSAC-T's and SAC's alpha = e)
    assert (p.algo.critic_loss, p.algo.init_log_alpha) == ("official-2025", 1.0)
    assert build_config(algo="sac", protocol="paper").algo.init_log_alpha == 1.0
    for algo in ("dsacv1", "dsac-t-no-va"):  # one critic loss without the adjustment
        assert build_config(algo=algo).algo.critic_loss == "paper"
    assert build_config(critic_loss="paper", init_log_alpha=0.0).algo == dataclasses.replace(
        p.algo, critic_loss="paper", init_log_alpha=0.0)  # the paper's text: two flags
    # the algorithm's own preset wins (TD3's delayed actor); explicit settings win over both
    assert build_config(algo="td3", protocol="sample-efficient").algo.policy_delay == 2
    assert build_config(algo="sac", protocol="sample-efficient").algo.policy_delay == 1
    assert build_config(protocol="sample-efficient", warmup=5000, critic_lr=1e-3).algo.critic_lr == 1e-3


@pytest.mark.parametrize("algo", ["dsac-t", "dsacv1", "sac", "rac-sac"])
def test_the_fast_protocol_is_sample_efficients_loop_with_crossqs_critic(algo):
    fast, se = build_config(algo=algo, protocol="fast"), build_config(algo=algo,
                                                                     protocol="sample-efficient")
    assert (fast.run.samples_per_iteration, fast.run.updates_per_iteration, fast.run.warmup) == (
        1, 1, 256)
    crossq = dict(hidden_sizes=(256, 256), activation="relu", critic_norm="batchrenorm",
                  target_networks=False, adam_beta1=0.5, critic_lr=1e-3, actor_lr=1e-3,
                  policy_delay=3)
    assert dataclasses.replace(se.algo, **crossq) == fast.algo  # nothing else differs
    assert dataclasses.replace(se.run, protocol="fast") == fast.run
    assert build_config(algo=algo, protocol="fast", hidden_sizes=(64, 64)).algo.hidden_sizes == (
        64, 64)  # explicit settings win


@pytest.mark.parametrize("settings", [dict(protocol="fast"), dict(critic_norm="batchrenorm"),
                                      dict(target_networks=False)])
@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_td3_and_ddpg_refuse_crossqs_critic_when_configured(algo, settings):
    with pytest.raises(ConfigError, match="td3/ddpg keep their target networks"):
        build_config(algo=algo, **settings)


@pytest.mark.parametrize("kw,msg", [
    (dict(bogus=1), "unknown option"), (dict(gamma=1.5), "gamma"), (dict(tau=0.0), "tau"),
    (dict(critic_loss="x"), "critic_loss"), (dict(iterations=-1), "iterations"),
    (dict(critic_loss="official", variance_adjustment=False), "variance_adjustment=True"),
    (dict(actor_lr="fast"), "actor_lr must be of type float"),
    (dict(twin_critics=1), "twin_critics must be of type bool"),
    (dict(reward_scale=0.0), "reward_scale"), (dict(hidden_sizes=(0,)), "hidden_sizes"),
    (dict(algo="sac", ensemble_size=1), "ensemble_size must be 0"),
    (dict(algo="ppo", clip_ratio=0.0), "clip_ratio"),
    (dict(algo="trpo", gae_lambda=1.5), "gae_lambda"),
    (dict(bias_every=7, eval_every=5), "multiple of eval_every"),
    (dict(algo="ppo", bias_every=10, eval_every=10), "does not read --bias-every"),
    (dict(algo="ppo", rollout_steps=0), "rollout_steps"),
    (dict(bias_tail="complete"), "bias_tail must be rollout or truncated"),
    (dict(bias_every=10, eval_every=10, env_backend="envpool"), "bias_tail=truncated"),
    (dict(algo="ppo", rollout_steps=300, num_envs=7), "multiple of num_envs"),
])
def test_invalid_values_are_rejected(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        build_config(**kw)


def test_json_round_trip_and_unknown_keys():
    c = build_config(algo="dsacv1", seed=7, hidden_sizes=(64, 64))
    again = config_from_dict(json.loads(c.to_json()))
    assert again == c
    bad = json.loads(c.to_json())
    bad["algo"]["nonsense"] = 1
    with pytest.raises(ConfigError, match="nonsense"):
        config_from_dict(bad)


def test_flop_count_by_hand_for_a_tiny_net():
    cfg = build_config(hidden_sizes=(4,), algo="dsac-t").algo
    f = flops_per_iteration(cfg, obs_dim=3, act_dim=1, batch=1)
    c_f = 2 * (4 * 4 + 4 * 2)  # critic [4, 4, 2]
    a_f = 2 * (3 * 4 + 4 * 2)  # actor [3, 4, 2]
    critic = a_f + 2 * c_f * 3 + 2 * (c_f - 2 * 4 * 4)
    actor = a_f + 2 * c_f * 2 + a_f + (a_f - 2 * 3 * 4)
    assert f["critic_step"] == critic and f["actor_step"] == actor
    assert f["per_iteration"] == critic + actor / 2


# --- settings the algorithm does not read ----------------------------------------

@pytest.mark.parametrize("kw,needle", [
    (dict(algo="td3", xi=5.0), "td3 does not read --xi (xi) (a setting of dsac-t"),
    (dict(algo="td3", gae_lambda=0.5), "td3 does not read --gae-lambda"),
    (dict(algo="dsac-t", ensemble_size=4), "dsac-t does not read --ensemble-size"),
    (dict(algo="ppo", warmup=100), "ppo does not read --warmup (warmup): it is an off-policy"),
    (dict(algo="trpo", samples_per_iteration=5), "trpo does not read --samples-per-iteration"),
    (dict(algo="dsac-t", rollout_steps=100), "dsac-t does not read --rollout-steps"),
    (dict(algo="trpo", actor_lr=1e-3), "trpo does not read --actor-lr"),
    (dict(algo="ppo", value_epochs=3), "ppo does not read --value-epochs"),
    (dict(algo="dsacv1", xi=5.0), "variance_adjustment is off"),
    (dict(algo="dsac-t", fixed_bound=10.0), "variance_adjustment is on"),
    (dict(algo="dsac-t", critic_loss="paper", huber_delta=10.0), "not 'official-2025'"),
    (dict(algo="sac", rac_beta_max=2.0), "ensemble_size is 0"),
    (dict(algo="rac-sac", twin_critics=False), "ensemble_size (10) sets the critics"),
    (dict(algo="ddpg", target_noise=0.3), "target_policy_smoothing is off"),
])
def test_a_setting_the_algorithm_does_not_read_is_refused(kw, needle):
    with pytest.raises(ConfigError) as info:
        build_config(**kw)
    assert needle in str(info.value), str(info.value)


def test_settings_that_are_read_are_accepted():
    assert build_config(algo="dsacv1", variance_adjustment=True, xi=5.0).algo.xi == 5.0
    assert build_config(algo="dsac-t", critic_loss="official-2025",
                        huber_delta=10.0).algo.huber_delta == 10.0
    assert build_config(algo="sac", ensemble_size=4, rac_beta_max=2.0).algo.rac_beta_max == 2.0
    assert build_config(algo="ddpg", target_policy_smoothing=True,
                        target_noise=0.3).algo.target_noise == 0.3
    p = build_config(algo="ppo", rollout_steps=100, batch_size=50)
    assert (p.run.rollout_steps, p.run.batch_size) == (100, 50)
    assert build_config(env_id="Hopper-v4", algo="ppo").algo.gamma == 0.999  # task table


def test_each_family_has_its_own_config_class():
    from dsact.config import DSACConfig, PPOConfig, SACConfig, TD3Config, TRPOConfig
    kinds = {a: type(build_config(algo=a).algo) for a in ("dsac-t", "dsacv1", "sac", "rac-sac",
                                                          "td3", "ddpg", "ppo", "trpo")}
    assert kinds == {"dsac-t": DSACConfig, "dsacv1": DSACConfig, "sac": SACConfig,
                     "rac-sac": SACConfig, "td3": TD3Config, "ddpg": TD3Config,
                     "ppo": PPOConfig, "trpo": TRPOConfig}
    assert not hasattr(kinds["td3"](), "xi") and not hasattr(kinds["trpo"](), "actor_lr")


def test_with_settings_follows_the_same_rules():
    c = build_config(algo="dsac-t", seed=3)
    d = with_settings(c, seed=4, gamma=0.9)
    assert (d.run.seed, d.algo.gamma, c.run.seed, c.algo.gamma) == (4, 0.9, 3, 0.99)
    with pytest.raises(ConfigError, match="does not read --gae-lambda"):
        with_settings(c, gae_lambda=0.9)
    with pytest.raises(ConfigError, match="cannot be changed"):
        with_settings(c, algo="sac")
    with pytest.raises(ConfigError, match="gamma must be in"):
        with_settings(c, gamma=2.0)


# --- config files of older versions -----------------------------------------------------------

DATA = Path(__file__).parent / "data" / "config-v1"
_V1_SETTINGS = {"dsac-t": dict(xi=2.5, critic_loss="official"),
                      "td3": dict(exploration_noise=0.2), "ppo": dict(ppo_epochs=3)}


@pytest.mark.parametrize("algo", ["dsac-t", "dsacv1", "td3", "rac-sac", "ppo", "trpo"])
def test_config_json_written_before_the_per_family_configs_still_loads(algo):
    """tests/data/config-v1/config_*.json were written by the first config layout (one flat
    algorithm section with every family's fields, no config_version)."""
    old = json.loads((DATA / f"config_{algo}.json").read_text())
    assert "config_version" not in old and "gae_lambda" in old["algo"] and "xi" in old["algo"]
    cfg = config_from_dict(old)
    # a file from before the switch describes a run whose alpha started at 1 at any scale
    # (log alpha 0: the paper protocol's start then)
    before = ({"init_alpha_scaling": "fixed", "init_log_alpha": 0.0}
              if hasattr(cfg.algo, "init_alpha_scaling") else {})
    fresh = build_config(env_id="Pendulum-v1", algo=algo, seed=3, iterations=100,
                         hidden_sizes=(8, 8), **_V1_SETTINGS.get(algo, {}), **before)
    assert cfg == fresh  # every value the algorithm reads is kept, the rest dropped
    defaults = type(cfg.algo)()
    for name, value in dataclasses.asdict(cfg.algo).items():
        if name in ("encoder", "conv_channels", "conv_kernels", "conv_strides", "critic_norm",
                    "risk_lambda", "caps_temporal",
                    "caps_spatial", "caps_sigma", "critic_network", "critic_width",
                    "critic_blocks", "renorm_momentum", "renorm_warmup", "target_networks",
                    "adam_beta1", "critic_hidden_sizes", "obs_norm", "actor_network",
                    "actor_width", "actor_blocks", "actor_norm", "actor_zero_mean",
                    "actor_warmup"):  # added after that
            # layout: their defaults
            assert value == getattr(defaults, name)
            continue
        if name == "init_alpha_scaling":
            assert value == "fixed" and defaults.init_alpha_scaling == "down"
            continue
        assert old["algo"][name] == (list(value) if isinstance(value, tuple) else value)
    again = config_from_dict(json.loads(cfg.to_json()))
    assert again == cfg and json.loads(cfg.to_json())["config_version"] == 2


def test_new_config_files_are_strict():
    c = json.loads(build_config(algo="td3").to_json())
    c["algo"]["xi"] = 3.0  # a field of another family: only old files may carry those
    with pytest.raises(ConfigError, match="unknown key.*xi"):
        config_from_dict(c)
    c = json.loads(build_config(algo="td3").to_json())
    c["config_version"] = 99
    with pytest.raises(ConfigError, match="newer dsact"):
        config_from_dict(c)


def test_model_and_policy_files_written_before_the_change_still_load(tmp_path):
    import numpy as np
    from dsact import DSACT, load_policy

    from conftest import assert_equal_to_rounding

    obs, actions = np.load(DATA / "obs.npy"), np.load(DATA / "actions.npy")
    model = DSACT.load(DATA / "model_dsac-t.dsact", out=str(tmp_path))
    # the actions were computed on another CPU: equal to float32 rounding, not bit for bit
    assert_equal_to_rounding(model.predict(obs)[0], actions)
    policy, meta = load_policy(DATA / "policy_dsac-t.msgpack")
    assert_equal_to_rounding(policy(obs), actions)  # the policy of the same run
    np.testing.assert_array_equal(policy(obs), model.predict(obs)[0])  # same process: exact
    assert meta["config"]["run"]["algo"] == "dsac-t"


# --- help text from the field docstrings --------------------------------------------------------

def test_every_field_has_a_one_line_docstring():
    from dsact.config import RunConfig, algo_config_classes, field_docs
    for cls in [RunConfig, *algo_config_classes()]:
        docs = field_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
        assert not missing, (cls.__name__, missing)


def test_a_field_has_one_type_and_default_in_every_family():
    from dsact.config import algo_config_classes
    seen = {}
    for cls in algo_config_classes():
        for f in dataclasses.fields(cls):
            key = (str(f.type), f.default)
            assert seen.setdefault(f.name, key) == key, (cls.__name__, f.name)


def test_the_default_alpha_scaling_is_down():
    assert build_config(algo="dsac-t").algo.init_alpha_scaling == "down"
    assert build_config(algo="sac").algo.init_alpha_scaling == "down"
    with pytest.raises(ConfigError, match="init_alpha_scaling must be one of down, follow, fixed"):
        build_config(algo="dsac-t", init_alpha_scaling="up")
    with pytest.raises(ConfigError, match="alpha_follows_reward_scale was replaced by"
                                          " init_alpha_scaling"):
        build_config(algo="dsac-t", alpha_follows_reward_scale=False)


def test_a_run_section_from_before_the_rollout_estimate_keeps_the_truncated_one():
    """New runs complete the value-bias returns past the time limit; a config.json written
    before that setting existed describes a run whose estimate was truncated, and a resumed
    run goes on with it."""
    assert build_config().run.bias_tail == "rollout"
    d = json.loads(build_config(bias_every=10, eval_every=10).to_json())
    del d["run"]["bias_tail"]
    cfg = config_from_dict(d)
    assert cfg.run.bias_tail == "truncated"
    assert config_from_dict(json.loads(cfg.to_json())) == cfg
    d["run"]["bias_tail"] = "rollout"
    assert config_from_dict(d).run.bias_tail == "rollout"
    # a run that estimated no bias keeps the default: the setting has no effect on it
    d = json.loads(build_config().to_json())
    del d["run"]["bias_tail"]
    assert config_from_dict(d).run.bias_tail == "rollout"
    # truncated with EnvPool is fine: only the rollout steps past the limit
    assert build_config(bias_every=10, eval_every=10, env_backend="envpool",
                        bias_tail="truncated").run.bias_tail == "truncated"


@pytest.mark.parametrize("old, now", [(True, "follow"), (False, "fixed"), (None, "fixed")])
def test_config_files_of_the_boolean_switch_load_as_they_ran(old, now):
    """Older versions wrote alpha_follows_reward_scale (a bool); files from before it have
    neither key, and their alpha started at exp(init_log_alpha) at any scale."""
    d = json.loads(build_config(algo="dsac-t", reward_scale=10.0).to_json())
    del d["algo"]["init_alpha_scaling"]
    if old is not None:
        d["algo"]["alpha_follows_reward_scale"] = old
    cfg = config_from_dict(d)
    assert cfg.algo.init_alpha_scaling == now
    assert config_from_dict(json.loads(cfg.to_json())) == cfg


@pytest.mark.parametrize("flag, value", [("--no-alpha-follows-reward-scale", "fixed"),
                                         ("--alpha-follows-reward-scale", "follow"),
                                         ("--init-alpha-scaling=down", "down")])
def test_the_old_alpha_flags_keep_their_meaning(flag, value):
    from dsact.cli import build_parser

    assert build_parser().parse_args(["train", flag]).init_alpha_scaling == value
