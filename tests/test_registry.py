"""The algorithm registry, the trainer/algorithm protocol, and which settings each algorithm
reads."""

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import registry
from dsact.algos import Batch
from dsact.algos.onpolicy import Rollout, Samples
from dsact.algos.protocol import OffPolicyLearner, OnPolicyLearner, members
from dsact.config import (OFF_POLICY_RUN_FIELDS, ON_POLICY_RUN_FIELDS, TRAINER_READ_ALGO_FIELDS,
                          ConfigError, RunConfig, build_config)
from dsact.config import unread as config_unread
from dsact.config.resolve import check_for_observations

OBS, ACT, B = 3, 2, 8


def test_each_entry_is_complete_and_its_preset_names_real_fields():
    run_fields = {f.name for f in dataclasses.fields(RunConfig)}
    for name, spec in registry.ALGORITHMS.items():
        assert spec.name == name and spec.summary
        algo_fields = {f.name for f in dataclasses.fields(spec.config)}
        assert set(spec.preset) <= run_fields | algo_fields, (name, set(spec.preset) - run_fields - algo_fields)
        trainer = spec.trainer_class()
        assert trainer.on_policy == spec.on_policy
        protocol = OnPolicyLearner if spec.on_policy else OffPolicyLearner
        cfg = build_config(algo=name).algo
        algo = registry.make_algorithm(name, cfg, OBS, -np.ones(ACT), np.ones(ACT))
        assert type(algo) is spec.algorithm_class()
        missing = [m for m in members(protocol) if not hasattr(algo, m)]
        assert not missing and isinstance(algo, protocol), (name, missing)
        assert isinstance(cfg, spec.config)
        for key, value in spec.preset.items():
            assert getattr(cfg if key in algo_fields else build_config(algo=name).run, key) == value


def test_the_protocols_list_what_the_trainers_call():
    assert members(OffPolicyLearner) == ("diagnostic_metrics", "host_act", "init",
                                         "make_act_fn", "make_bias_probe", "multi_step",
                                         "policy_actor", "step")
    assert members(OnPolicyLearner) == ("diagnostic_metrics", "init", "make_act_fn",
                                        "make_sample_fn", "policy_actor", "prepare", "step",
                                        "updates_per_batch")


def test_cli_api_bench_and_suite_read_the_registry(monkeypatch, capsys):
    """A new entry shows up everywhere without touching another table."""
    from dsact import cli
    from dsact.experiments import suite

    extra = dataclasses.replace(registry.ALGORITHMS["sac"], name="sac-fast",
                                preset={"twin_critics": True, "actor_lr": 3e-4},
                                summary="test entry")
    monkeypatch.setitem(registry.ALGORITHMS, "sac-fast", extra)
    cfg = build_config(algo="sac-fast")
    assert cfg.algo.actor_lr == 3e-4 and type(cfg.algo).__name__ == "SACConfig"
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    assert "sac-fast (test entry)" in helptext
    assert "--algo sac-fast: 0.0003" in helptext  # the preset shows in --actor-lr's help
    runs = suite.plan("benchmark", tasks=["Hopper"], algos=["sac-fast"], seeds=[1], iterations=10)
    assert [r.algo for r in runs] == ["sac-fast"]
    from dsact.bench import flops_per_iteration
    assert flops_per_iteration(cfg.algo, 3, 1, 4, "sac-fast")["per_iteration"] > 0


def test_unknown_names_are_one_clear_error():
    with pytest.raises(ConfigError, match="unknown algo 'nope'; choose one of dsac-t, dsacv1"):
        registry.get("nope")
    with pytest.raises(ConfigError, match="takes a SACConfig"):
        registry.make_algorithm("sac", build_config(algo="td3").algo, OBS, -np.ones(ACT), np.ones(ACT))


# --- each algorithm reads exactly its config's fields (minus the ones unread() names) ---------

class _Recorder:
    """Makes a config whose attribute reads are recorded."""

    def __init__(self, cfg):
        names = {f.name for f in dataclasses.fields(cfg)}
        self.seen = seen = set()

        class Recording(type(cfg)):
            def __getattribute__(self, name):
                if name in names:
                    seen.add(name)
                return object.__getattribute__(self, name)

        self.cfg = Recording(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)})


def _batch():
    r = np.random.default_rng(0)
    return Batch(*(jnp.asarray(x, jnp.float32) for x in (
        r.normal(size=(B, OBS)), r.uniform(-1, 1, (B, ACT)), r.normal(size=B),
        r.normal(size=(B, OBS)), r.uniform(size=B) < 0.3)))


def _exercise_off_policy(algo):
    state = algo.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    obs = np.zeros((B, OBS), np.float32)
    for phase in (0, 1, None):
        jax.eval_shape(lambda s, b, p=phase: algo._train_step(s, b, phase=p), state, _batch())
    for det in (True, False):
        jax.eval_shape(lambda p, o, k, d=det: algo.act(p, o, k, d), state.actor, obs, key)
    algo.host_act(jax.device_get(state.actor), obs, np.random.default_rng(0))
    jax.eval_shape(algo.bias_probe, state, obs, key)
    jax.eval_shape(algo.make_bias_probe(), state, obs, key, 0)
    jax.eval_shape(algo.policy_actor, state)


def _exercise_on_policy(algo):
    state = algo.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    jax.eval_shape(algo._prepare, state, Rollout(z(4, 2, OBS), z(4, 2, ACT), z(4, 2), z(4, 2),
                                                 z(4, 2, OBS), z(4, 2), z(4, 2)))
    jax.eval_shape(algo._step, state, Samples(z(B, OBS), z(B, ACT), z(B), z(B), z(B)))
    jax.eval_shape(algo.make_sample_fn(), state.actor, z(1, OBS), key, 0)
    for det in (True, False):
        jax.eval_shape(lambda p, o, k, d=det: algo.act(p, o, k, d), state.actor, z(B, OBS), key)
    algo.updates_per_batch(2000, 500)


CASES = [(name, {}) for name in registry.ALGORITHMS] + [
    ("dsac-t", {"critic_loss": "official"}), ("dsac-t", {"critic_loss": "official-2025"}),
    ("dsacv1", {"variance_adjustment": True}), ("td3", {"target_policy_smoothing": False}),
    ("dsac-t", {"critic_network": "simba", "critic_width": 8, "critic_blocks": 1}),
    ("sac", {"critic_network": "simba", "critic_width": 8, "critic_blocks": 1}),
    ("dsac-t", {"obs_norm": True}), ("sac", {"obs_norm": True}), ("td3", {"obs_norm": True}),
    *((n, {"critic_norm": "batchrenorm", "renorm_momentum": 0.9, "renorm_warmup": 5,
           "target_networks": False, "adam_beta1": 0.5}) for n in ("dsac-t", "sac")),
    ("rac-sac", {"critic_norm": "batchrenorm"}), ("dsac-t", {"critic_norm": "batchrenorm"}),
    ("dsac-t", {"actor_norm": "batchrenorm", "renorm_momentum": 0.9, "renorm_warmup": 5}),
    ("sac", {"actor_norm": "batchrenorm", "obs_norm": True}),
    ("rac-sac", {"actor_norm": "batchrenorm", "critic_norm": "batchrenorm"}),
    ("dsac-t", {"critic_hidden_sizes": (8,)}), ("td3", {"critic_hidden_sizes": (8,)}),
    ("dsac-t", {"actor_network": "simba", "actor_width": 8, "actor_blocks": 1}),
    ("td3", {"actor_network": "simba", "actor_width": 8, "actor_blocks": 1}),
    ("sac", {"actor_network": "simba", "critic_network": "simba", "actor_width": 8,
             "critic_width": 8}),
    ("rac-sac", {"actor_network": "simba", "critic_hidden_sizes": (8,)}),
]


@pytest.mark.parametrize("name,settings", CASES, ids=[f"{n}{s}" for n, s in CASES])
def test_each_algorithm_reads_exactly_the_settings_it_accepts(name, settings):
    """Every field build_config accepts explicitly is read by the algorithm's code (init,
    update, acting, bias probe), and none that it refuses is: the refusal is never wrong and
    never missing."""
    both_set = settings.get("actor_network") == "simba" and (
        settings.get("critic_network") == "simba" or settings.get("critic_hidden_sizes"))
    sizes = {} if both_set else {"hidden_sizes": (4,)}  # else hidden_sizes sets no network
    cfg = build_config(algo=name, **sizes, **settings).algo
    rec = _Recorder(cfg)
    # the checks that need the env's observations, which a run makes before the algorithm
    check_for_observations(name, rec.cfg, OBS)
    algo = registry.make_algorithm(name, rec.cfg, OBS, -np.ones(ACT), np.ones(ACT))
    (_exercise_on_policy if registry.get(name).on_policy else _exercise_off_policy)(algo)
    # fields the trainer reads for the algorithm are tested where it reads them
    # (test_algorithm.py::test_initial_alpha_scales_with_the_reward_scale)
    fields = {f.name for f in dataclasses.fields(cfg)} - set(TRAINER_READ_ALGO_FIELDS)
    unread = set(config_unread(cfg))
    assert rec.seen == fields - unread, (
        f"read but refused: {sorted(rec.seen & unread)}; accepted but never read:"
        f" {sorted(fields - unread - rec.seen)}")


# --- the trainers call exactly the protocol ------------------------------------------------------

class _OnlyProtocol:
    """An algorithm seen through its protocol: any other attribute is a test failure."""

    def __init__(self, algo, protocol):
        self._algo, self._allowed = algo, set(members(protocol))

    def __getattr__(self, name):
        if name not in self._allowed:
            raise AssertionError(f"the trainer used algo.{name}, which its protocol does not list")
        return getattr(self._algo, name)


@pytest.mark.slow
@pytest.mark.parametrize("name,extra", [
    ("dsac-t", dict(bias_every=10, updates_per_iteration=2)),
    ("td3", dict(host_acting=False)),
    ("ppo", dict(rollout_steps=100, batch_size=50, ppo_epochs=2)),
    ("trpo", dict(rollout_steps=100, batch_size=100)),
    # the categorical forms, on a Discrete action space
    ("dsac-t", dict(env_id="CartPole-v1", bias_every=10, protocol="fast")),
    ("sac", dict(env_id="CartPole-v1", host_acting=False)),
])
def test_the_trainers_call_nothing_but_the_protocol(monkeypatch, tmp_path, tiny_hparams, name, extra):
    from dsact import training as train

    spec = registry.get(name)
    protocol = OnPolicyLearner if spec.on_policy else OffPolicyLearner
    real = registry.algorithm_for_run
    monkeypatch.setattr(registry, "algorithm_for_run",
                        lambda c, s: _OnlyProtocol(real(c, s), protocol))
    hp = dict(tiny_hparams)
    if spec.on_policy:
        hp.pop("warmup")
    cfg = build_config(**{"env_id": "dsact-test/Point-v0", "algo": name, "iterations": 20,
                          "seed": 1, "checkpoint_every": 10, **hp, **extra})
    t = train.make_trainer(cfg, tmp_path / "run")
    assert type(t) is spec.trainer_class()
    t.run(20)
    t.save_policy(tmp_path / "p.msgpack")
    t.close()
    resumed = train.resume_run(tmp_path / "run", 30)
    resumed.run(30)
    resumed.close()
    assert resumed.iteration == 30


def test_a_trainer_refuses_the_other_kind_of_algorithm(tmp_path, tiny_hparams):
    from dsact.training import Trainer
    from dsact.training import OnPolicyTrainer

    hp = {k: v for k, v in tiny_hparams.items() if k != "warmup"}
    with pytest.raises(ConfigError, match="ppo is on-policy; Trainer cannot run it.*make_trainer"):
        Trainer(build_config(env_id="dsact-test/Point-v0", algo="ppo", **hp), tmp_path / "a")
    with pytest.raises(ConfigError, match="sac is off-policy; OnPolicyTrainer"):
        OnPolicyTrainer(build_config(env_id="dsact-test/Point-v0", algo="sac", **hp), tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_reading_a_config_does_not_import_jax():
    code = ("import sys, json; from dsact.config import build_config, config_from_dict;"
            " c = build_config(algo='td3'); config_from_dict(json.loads(c.to_json()));"
            " from dsact.cli import build_parser; build_parser().format_help();"
            " print('jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_run_field_scopes_cover_only_run_fields():
    run_fields = {f.name for f in dataclasses.fields(RunConfig)}
    assert set(OFF_POLICY_RUN_FIELDS) <= run_fields and set(ON_POLICY_RUN_FIELDS) <= run_fields
    assert not set(OFF_POLICY_RUN_FIELDS) & set(ON_POLICY_RUN_FIELDS)
