"""From settings to one validated :class:`~dsact.config.schema.Config`: the presets applied,
config.json read back, and every check of a configuration, here and only here.

:func:`build_config` resolves presets and explicit settings; a setting the chosen algorithm
does not read is an error that names both, so that no flag is silently ignored. Presets
(:mod:`dsact.config.presets`: the protocol's, the algorithm's, the task's) fill only the
fields not given explicitly, so ``algo="dsacv1", twin_critics=True`` is DSACv1 with twin
critics. :func:`validate` is the one gate every config passes (built, read back, changed):
field types, ranges, the combinations that cannot work, and (:func:`check_settings`) the settings an algorithm does
not read.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Callable, Mapping

import numpy as np

from ..runs import migrate
from .. import registry
from ..errors import ConfigError
from . import presets
from .presets import PROTOCOL_PRESETS
from .schema import (ACTIVATIONS, BIAS_TAILS, CONFIG_VERSION, CONV_CHANNELS, CONV_KERNELS,
                     CONV_STRIDES, conv_output_shape, CRITIC_LOSSES,
                     NETWORKS, CRITIC_NORMS, ACTOR_NORMS, EVALUATORS, INIT_ALPHA_SCALINGS,
                     OFF_POLICY_RUN_FIELDS, ON_POLICY_RUN_FIELDS, SAMPLERS, AlgoConfig, Config,
                     DSACConfig, RunConfig, SACConfig, TD3Config, field_kinds, field_names)

MAX_SEED = 2**32 - 1


# --- building, reading, changing --------------------------------------------------------------

def build_config(**settings: Any) -> Config:
    """Resolve presets and ``settings`` into one validated :class:`Config`.

    ``settings`` may name any field of :class:`RunConfig` or of the chosen algorithm's
    config class (``algo``, default ``dsac-t``; see :mod:`dsact.registry`). Presets (the
    algorithm's, ``protocol``'s and the per-task table's) fill only the fields not given. A
    setting the algorithm does not read is a :class:`ConfigError` naming both.
    """
    from ..envs.tasks import TASKS, task_for_env

    if settings.get("env_id") in TASKS:  # a task's name (CarRacing) stands for its env id
        settings = {**settings, "env_id": TASKS[settings["env_id"]].env_id}
    spec = registry.get(settings.get("algo", RunConfig.algo))
    _check_settings_exist(spec, settings)
    protocol = _check_protocol(settings.get("protocol", RunConfig.protocol))
    run_names, algo_names = field_names(RunConfig), field_names(spec.config)
    resolved: dict[str, Any] = {}
    task = task_for_env(settings.get("env_id", RunConfig.env_id))
    for layer, values in presets.layers(spec.preset, spec.on_policy, protocol,
                                        task.name if task is not None else None):
        # a task's value applies only where the algorithm reads it (no rollout size for SAC)
        resolved.update({k: v for k, v in values.items()
                         if layer != "task" or k in run_names | algo_names})
    resolved.update(settings)
    if resolved.get("sampler") in ("ray", "ray-async") and "num_envs" not in settings:
        resolved["num_envs"] = resolved.get("num_samplers", 1)  # one env per Ray sampler
    resolved = _tuples(resolved)
    run = RunConfig(**{k: v for k, v in resolved.items() if k in run_names})
    algo = spec.config(**{k: v for k, v in resolved.items() if k in algo_names})
    return validate(Config(run=run, algo=algo), settings)


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Read a config written by :meth:`Config.to_dict` (config.json), of this layout version
    or an older one (:func:`dsact.runs.migrate.upgrade_algo_section`)."""
    if not isinstance(data, Mapping) or set(data) - {"config_version", "run", "algo"}:
        raise ConfigError("a config must be an object with the keys 'run' and 'algo'")
    version = data.get("config_version", 1)
    if version not in (1, CONFIG_VERSION):
        raise ConfigError(f"config_version {version!r} is not one this dsact reads (1 or"
                          f" {CONFIG_VERSION}); it was written by a newer dsact")
    run = _from_mapping(RunConfig, migrate.upgrade_run_section(data.get("run", {})), "run")
    algo_cls = registry.get(run.algo).config
    section = migrate.upgrade_algo_section(data.get("algo", {}), version,
                                           field_names(algo_cls), all_algo_fields())
    return validate(Config(run=run, algo=_from_mapping(algo_cls, section, "algo")))


def with_settings(config: Config, **settings: Any) -> Config:
    """``config`` with ``settings`` changed, under :func:`build_config`'s rules (each must be
    read by the algorithm); the algorithm itself stays."""
    spec = registry.get(config.run.algo)
    if settings.get("algo", spec.name) != spec.name:
        raise ConfigError(f"this config is {spec.name}'s; the algorithm cannot be changed"
                          f" to {settings['algo']!r} (build a new config instead)")
    _check_settings_exist(spec, settings)
    settings = _tuples(settings)
    run_names = field_names(RunConfig)
    run = dataclasses.replace(config.run, **{k: v for k, v in settings.items() if k in run_names})
    algo = dataclasses.replace(config.algo, **{k: v for k, v in settings.items()
                                               if k not in run_names})
    return validate(Config(run=run, algo=algo), settings)


def task_overrides(env_id: str) -> dict[str, Any]:
    """The per-task defaults for ``env_id`` (e.g. gamma 0.999 for any Hopper version), from
    :data:`dsact.config.presets.TASK_PRESETS`."""
    from ..envs.tasks import task_for_env
    task = task_for_env(env_id)
    return dict(presets.TASK_PRESETS.get(task.name, {})) if task is not None else {}


def algo_config_classes() -> list[type]:
    """The family config classes of the registered algorithms, in registry order."""
    out: list[type] = []
    for spec in registry.ALGORITHMS.values():
        if spec.config not in out:
            out.append(spec.config)
    return out


def all_algo_fields() -> set[str]:
    """Every field of any registered algorithm's config."""
    return set().union(*(field_names(c) for c in algo_config_classes()))


# --- the one gate -----------------------------------------------------------------------------

def validate(config: Config, settings: Mapping[str, Any] = (), env_spec=None,
             env_instance: bool = False, eval_env_instance: bool = False) -> Config:
    """``config`` if it can run, else a :class:`ConfigError` saying what to change: the run's
    fields (:func:`check_run`), the algorithm's (:func:`check_algo`) and, of the explicit
    ``settings`` that made it, any the algorithm does not read with the others as they are
    (:func:`unread`). With the env's ``env_spec`` (:class:`dsact.envs.EnvSpec`), also what
    depends on its observations and actions (:func:`check_for_observations`,
    :func:`check_for_actions`); ``env_instance`` /
    ``eval_env_instance``: the run trains / evaluates on the user's env object, not on envs
    made from the id (:func:`check_for_env_instance`). Every check of a configuration is
    here, so a trainer built from a config that passes does not refuse it later."""
    spec = registry.get(config.run.algo)
    if not isinstance(config.algo, spec.config):
        raise ConfigError(f"{spec.name} takes a {spec.config.__name__}, not a"
                          f" {type(config.algo).__name__}")
    check_run(config.run)
    check_algo(config.algo)
    why = unread(config.algo)
    for name in sorted(set(settings) & set(why)):
        raise ConfigError(f"{spec.name} does not read {_flag(name)} here: {why[name]}; remove it")
    if env_spec is not None:
        check_for_observations(config.run.algo, config.algo, env_spec.obs_shape)
        check_for_actions(config.run.algo, config.algo, getattr(env_spec, "n_actions", 0))
    if env_instance or eval_env_instance:
        check_for_env_instance(config.run, env_instance, eval_env_instance)
    return config


def observation_shape(obs_dim) -> tuple[int, ...]:
    """A flat size (int) or an image shape (H, W, C) as a shape tuple."""
    shape = (int(obs_dim),) if np.ndim(obs_dim) == 0 else tuple(int(x) for x in obs_dim)
    if len(shape) not in (1, 3) or min(shape) < 1:
        raise ConfigError(f"observations must be flat vectors or (height, width, channels)"
                          f" images; got shape {shape}")
    return shape


def check_for_observations(algo_name: str, algo: AlgoConfig, obs_dim) -> None:
    """What an algorithm's settings need of the observations (``obs_dim``: a flat size or an
    image shape): the conv encoder's settings apply to images of at least its field; CAPS's
    spatial noise, SimBa's actor, obs_norm, the actor's batch renormalisation and RAC-SAC's
    beta input take flat vectors. Every algorithm is built through this
    (:func:`dsact.registry.make_algorithm`)."""
    shape = observation_shape(obs_dim)
    if len(shape) == 1:
        if hasattr(algo, "encoder") and (algo.encoder != "separate"
                                         or tuple(algo.conv_channels) != CONV_CHANNELS
                                         or tuple(algo.conv_kernels) != CONV_KERNELS
                                         or tuple(algo.conv_strides) != CONV_STRIDES):
            raise ConfigError(
                f"encoder / conv_channels / conv_kernels / conv_strides apply to image"
                f" observations; this env's observations are flat ({shape[0]} values): leave"
                f" them at their defaults")
        return
    if getattr(algo, "ensemble_size", 0) > 0:
        raise ConfigError("RAC-SAC appends its beta to the observation, so it takes flat"
                          " observations only; for images use sac, dsac-t, td3 or ddpg")
    if not registry.get(algo_name).images:
        raise ConfigError(f"{algo_name} takes flat observations; for image observations (shape"
                          f" {shape}) use an off-policy algorithm: dsac-t, sac, td3 or ddpg")
    try:
        conv_output_shape(shape, algo.conv_channels, algo.conv_kernels, algo.conv_strides)
    except ValueError as exc:  # an image smaller than the encoder's field
        raise ConfigError(f"{exc}; the paper's encoder takes images of at least 96x96, smaller"
                          f" ones take a smaller encoder (conv_channels / conv_kernels /"
                          f" conv_strides, e.g. MinAtar's 16 / 3 / 1)") from None
    if getattr(algo, "caps_spatial", 0.0):
        raise ConfigError("caps_spatial perturbs flat observations; on images use"
                          " caps_temporal only")
    if getattr(algo, "actor_network", "mlp") != "mlp":
        raise ConfigError("actor_network simba takes flat observations; on images the actor"
                          " is the conv encoder and an MLP (leave actor_network mlp)")
    if getattr(algo, "obs_norm", False):
        raise ConfigError("obs_norm normalises flat observations; image pixels are"
                          " scaled to [0, 1] by the encoder (leave obs_norm off)")
    if (getattr(algo, "actor_network", "mlp") == "mlp"
            and getattr(algo, "actor_norm", "none") == "batchrenorm"):
        raise ConfigError("actor_norm batchrenorm takes flat observations only (on images the"
                          " critics' batch renormalisation, critic_norm batchrenorm, applies)")


def check_for_actions(algo_name: str, algo: AlgoConfig, n_actions: int) -> None:
    """What an algorithm's settings need of a Discrete action space (``n_actions`` > 0; 0, a
    continuous box, needs nothing): an algorithm with a categorical form (the DSAC family and
    sac), and none of the settings that only a continuous action has a meaning for."""
    if not n_actions:
        return
    registry.get(algo_name).check_discrete(n_actions)
    if getattr(algo, "caps_temporal", 0.0) or getattr(algo, "caps_spatial", 0.0):
        raise ConfigError("caps_temporal / caps_spatial measure distances between continuous"
                          " actions; a Discrete action space has none: leave them 0")
    if algo.actor_network == "mlp" and algo.actor_norm == "batchrenorm":
        raise ConfigError("actor_norm batchrenorm is the tanh-Gaussian actor's; a categorical"
                          " policy on a Discrete action space takes actor_norm none")
    if getattr(algo, "ensemble_size", 0):
        raise ConfigError("rac-sac's ensemble has no categorical form; on a Discrete action"
                          " space use sac or the DSAC family")
    moved = [name for name in ("log_std_min", "log_std_max") if hasattr(algo, name)
             and getattr(algo, name) != _default(type(algo), name)]
    if moved:
        raise ConfigError(f"{' / '.join(moved)} clamp{'s' if len(moved) == 1 else ''} the"
                          " tanh-Gaussian actor's log standard"
                          " deviation; a categorical policy on a Discrete action space has"
                          " none: leave them at their defaults")
    if getattr(algo, "actor_zero_mean", False):
        raise ConfigError("actor_zero_mean zeroes the tanh-Gaussian actor's mean head; a"
                          " categorical policy on a Discrete action space has none: leave it"
                          " off")
    target = getattr(algo, "target_entropy", None)
    if target is not None and not target <= math.log(n_actions):
        raise ConfigError(f"target_entropy {target:g} cannot be met: a policy over"
                          f" {n_actions} actions has an entropy of at most log {n_actions} ="
                          f" {math.log(n_actions):.3f} (the default is half of it)")


def _default(cls, name: str):
    """The dataclass default of field ``name`` of ``cls``."""
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


def check_for_env_instance(run: RunConfig, env: bool = True, eval_env: bool = False) -> None:
    """What a run on the user's env object (``env``; ``eval_env``: its evaluation env), not
    an env id, cannot do: the env settings that wrap an env id, several envs, the Ray samplers
    and evaluator (they make their envs from the id on each actor), the bias estimate (it
    makes its own envs)."""
    if run.evaluator == "ray":
        raise ConfigError("--evaluator ray makes its envs from the env id on a Ray actor;"
                          " it cannot use an env instance")
    if not env:
        return
    if (run.env_backend, run.action_repeat, run.end_without_reward, run.frame_stack,
            run.grayscale) != ("gymnasium", 1, 0, 1, False):
        raise ConfigError("env_backend, action_repeat, end_without_reward, frame_stack and"
                          " grayscale apply to env ids; an env instance is used as it is (wrap"
                          " it in dsact.envs.ActionRepeat, EndWithoutReward, StackFrames yourself)")
    if run.num_envs != 1:
        raise ConfigError("num_envs > 1 needs an env id, not an env instance")
    if run.sampler != "local":
        raise ConfigError(f"--sampler {run.sampler} makes its envs from the env id on each"
                          " Ray actor; it cannot use an env instance")
    if run.bias_every:
        raise ConfigError("bias_every needs an env id, not an env instance")


def check_run(run: RunConfig) -> RunConfig:
    """Types, ranges and combinations of the run's fields; returns ``run``."""
    _check_types(run)
    spec = registry.get(run.algo)
    _check_protocol(run.protocol)
    from ..envs import ENV_BACKENDS

    if run.env_backend not in ENV_BACKENDS:
        raise ConfigError(f"env_backend must be {' or '.join(ENV_BACKENDS)}; got"
                          f" {run.env_backend!r}")
    if run.end_without_reward < 0:
        raise ConfigError(f"end_without_reward must be >= 0 (0: never); got {run.end_without_reward}")
    # num_samplers before num_envs: num_envs defaults to it, and the flag given is named
    for name in ("action_repeat", "frame_stack", "iterations", "samples_per_iteration",
                 "updates_per_iteration", "num_samplers", "num_envs", "buffer_size", "batch_size", "eval_every",
                 "eval_episodes", "rollout_steps", "keep_checkpoints"):
        _positive_int(run, name)
    check_seed(run.seed)
    check_run_name(run.run_name)
    if run.eval_max_steps < 0:
        raise ConfigError(f"eval_max_steps must be >= 0 (0 = the env's own limit); got"
                          f" {run.eval_max_steps}")
    if run.bias_every < 0 or run.bias_episodes < 1:
        raise ConfigError("bias_every must be >= 0 and bias_episodes >= 1")
    if run.bias_every and run.bias_every % run.eval_every:
        raise ConfigError(f"bias_every ({run.bias_every}) must be a multiple of eval_every"
                          f" ({run.eval_every}): the bias is computed at evaluations")
    if run.bias_tail not in BIAS_TAILS:
        raise ConfigError(f"bias_tail must be {' or '.join(BIAS_TAILS)}; got {run.bias_tail!r}")
    if run.bias_every and run.bias_tail == "rollout" and run.env_backend == "envpool":
        raise ConfigError("bias_tail rollout plays episodes past the time limit, which EnvPool's"
                          " automatic reset does not allow: use bias_tail=truncated or the"
                          " gymnasium backend")
    if run.bias_every and spec.on_policy:
        raise ConfigError(f"{run.algo} learns no Q function, so it has no value bias;"
                          " use bias_every=0")
    for name in ("checkpoint_every", "warmup"):
        _non_negative(run, name)
    per_env = "rollout_steps" if spec.on_policy else "samples_per_iteration"
    if getattr(run, per_env) % run.num_envs:
        fix = (f"; try {_ray_envs_suggestion(run.samples_per_iteration, run.num_samplers)}"
               if run.sampler != "local" else "")
        raise ConfigError(
            f"{per_env} ({getattr(run, per_env)}) must be a multiple of num_envs"
            f" ({run.num_envs}): each env steps {per_env}/num_envs times{fix}")
    _check_sampler(run, spec)
    if not (math.isfinite(run.reward_scale) and run.reward_scale > 0):
        raise ConfigError(f"reward_scale must be a positive finite number; got {run.reward_scale}")
    if not spec.on_policy and run.batch_size > run.buffer_size:
        raise ConfigError(
            f"batch_size ({run.batch_size}) must not exceed buffer_size ({run.buffer_size})")
    return run


def check_algo(algo: AlgoConfig) -> AlgoConfig:
    """Types, ranges and the combinations of an algorithm config that cannot work; returns
    ``algo``."""
    _check_types(algo)
    names = field_names(type(algo))
    for name in sorted(names & set(_RULES)):
        _RULES[name](algo, name)
    if not algo.hidden_sizes or any(h < 1 for h in algo.hidden_sizes):
        raise ConfigError(f"hidden_sizes must be positive integers; got {algo.hidden_sizes}")
    if any(h < 1 for h in getattr(algo, "critic_hidden_sizes", ())):
        raise ConfigError(f"critic_hidden_sizes must be positive integers; got"
                          f" {algo.critic_hidden_sizes}")
    if "log_std_min" in names and algo.log_std_min >= algo.log_std_max:
        raise ConfigError("log_std_min must be smaller than log_std_max")
    for cls, check in _FAMILY_CHECKS.items():
        if isinstance(algo, cls):
            check(algo)
    return algo


def unread(algo: AlgoConfig) -> dict[str, str]:
    """Fields of ``algo`` that the update does not read with the other values as they are,
    each with the reason: e.g. DSACv1 (variance_adjustment off) reads no ``xi``.
    :func:`validate` refuses these when they are given explicitly; tests/test_registry.py
    proves each against the update's code."""
    out = {}
    if hasattr(algo, "caps_sigma") and not algo.caps_spatial:
        out["caps_sigma"] = "caps_spatial is 0 (no spatial smoothness term)"
    if getattr(algo, "critic_network", "simba") == "mlp":
        out.update(dict.fromkeys(("critic_width", "critic_blocks"),
                                 "critic_network is mlp (hidden_sizes sets the critics)"))
    elif hasattr(algo, "critic_network"):
        out["critic_norm"] = "critic_network is simba (its blocks have their own LayerNorms)"
        out["critic_hidden_sizes"] = "critic_network is simba (critic_width, critic_blocks)"
    if getattr(algo, "actor_network", "simba") == "mlp":
        out.update(dict.fromkeys(("actor_width", "actor_blocks"),
                                 "actor_network is mlp (hidden_sizes sets the actor)"))
    elif hasattr(algo, "actor_network") and algo.critic_network == "simba":
        out["hidden_sizes"] = ("actor_network and critic_network are simba (their widths and"
                               " blocks set both)")
    elif hasattr(algo, "actor_network") and algo.critic_hidden_sizes:
        out["hidden_sizes"] = ("actor_network is simba and critic_hidden_sizes sets the"
                               " critics")
    if hasattr(algo, "actor_network") and algo.actor_network != "mlp":
        out["actor_norm"] = "actor_network is simba (its blocks have their own LayerNorms)"
    if hasattr(algo, "renorm_momentum") and not renorm_reads(algo):
        out.update(dict.fromkeys(("renorm_momentum", "renorm_warmup"),
                                 "neither critic_norm nor actor_norm is batchrenorm"))
    for cls, fields_unread in _UNREAD.items():
        if isinstance(algo, cls):
            return {**out, **fields_unread(algo)}
    return out


def renorm_reads(algo: AlgoConfig) -> bool:
    """Whether a network of ``algo`` has batch renormalisation (so renorm_* are read)."""
    critic = algo.critic_network == "mlp" and algo.critic_norm == "batchrenorm"
    return critic or (algo.actor_network == "mlp" and algo.actor_norm == "batchrenorm")


def check_run_name(name) -> None:
    """A run name is one path component under ``--out`` (None: the default name): not empty,
    no separator, not ``.`` or ``..``, so a run directory never lands outside ``--out``."""
    if name is None:
        return
    bad = (not isinstance(name, str) or name.strip() == "" or name in (".", "..")
           or "/" in name or (os.sep != "/" and os.sep in name) or "\0" in name)
    if bad:
        raise ConfigError(f"run_name must be one directory name under --out (no '/', not"
                          f" empty, not '.' or '..'); got {name!r}: use --out for the folder")


def check_seed(seed, name: str = "seed") -> int:
    """A seed must be an integer in [0, 2**32 - 1] (numpy's and gymnasium's seeds are
    non-negative; JAX's PRNGKey takes at most 64 bits)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{name} must be an integer from 0 to {MAX_SEED}; got {seed!r}")
    return seed


# --- the run's checks ---------------------------------------------------------------------------

def _check_protocol(protocol) -> str:
    if protocol not in PROTOCOL_PRESETS:
        raise ConfigError(
            f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOL_PRESETS)}")
    return protocol


def _check_sampler(run: RunConfig, spec) -> None:
    if run.sampler not in SAMPLERS:
        raise ConfigError(f"sampler must be {', '.join(SAMPLERS)}; got {run.sampler!r}")
    if run.evaluator not in EVALUATORS:
        raise ConfigError(f"evaluator must be {' or '.join(EVALUATORS)}; got {run.evaluator!r}")
    if run.sampler != "ray-async" and run.ratio_tolerance != 2:
        raise ConfigError("ratio_tolerance is read only with --sampler ray-async")
    if run.sampler == "local":
        if run.num_samplers != 1:
            raise ConfigError("num_samplers is read only with --sampler ray or ray-async")
        if run.sampler_resource is not None:
            raise ConfigError("sampler_resource is read only with --sampler ray or ray-async")
        if run.ray_address is not None and run.evaluator != "ray":
            raise ConfigError("ray_address is read only with --sampler ray or --evaluator ray")
        return
    if spec.on_policy:
        raise ConfigError(f"{run.algo} is on-policy; --sampler ray runs the off-policy"
                          " trainer's sampling only")
    _positive_int(run, "num_samplers")
    if run.ratio_tolerance < 1:
        raise ConfigError(f"ratio_tolerance must be at least 1 (iteration); got"
                          f" {run.ratio_tolerance}: below it the learner and the samplers could"
                          " wait for each other for good")
    if run.num_envs % run.num_samplers:
        raise ConfigError(
            f"num_envs ({run.num_envs}) must be a multiple of num_samplers"
            f" ({run.num_samplers}): each Ray sampler steps num_envs/num_samplers envs;"
            f" try {_ray_envs_suggestion(run.samples_per_iteration, run.num_samplers)}")
    if not run.host_acting:
        raise ConfigError(f"--sampler {run.sampler} acts with the numpy policy on each sampler:"
                          " it needs --host-acting")


def _ray_envs_suggestion(samples: int, samplers: int) -> str:
    """Flags that make ``samplers`` Ray samplers work with ``samples`` per iteration:
    num_envs a multiple of the samplers that divides the samples, else other counts."""
    for envs in range(samplers, samples + 1, samplers):
        if samples % envs == 0:
            return f"--num-envs {envs}"
    fits = [d for d in range(2, samples + 1) if samples % d == 0][:4]
    return (f"--num-envs {samplers} --samples-per-iteration"
            f" {math.ceil(samples / samplers) * samplers}"
            + (f", or --num-samplers {' or '.join(map(str, fits))} with --num-envs the same"
               if fits else ""))


# --- the algorithms' checks ---------------------------------------------------------------------

def _check_dsac(c: DSACConfig) -> None:
    if c.critic_loss != "paper" and not c.variance_adjustment:
        raise ConfigError(
            f"critic_loss={c.critic_loss!r} is a variant of the variance-based adjustment;"
            " use it with variance_adjustment=True, or use critic_loss='paper'")


def _check_sac(c: SACConfig) -> None:
    if c.ensemble_size < 0 or c.ensemble_size == 1:
        raise ConfigError(f"ensemble_size must be 0 (off) or >= 2; got {c.ensemble_size}")
    if c.rac_beta_max < c.rac_beta_min:
        raise ConfigError("rac_beta_max must be >= rac_beta_min")


def _check_td3(c: TD3Config) -> None:
    if c.critic_norm == "batchrenorm" or c.actor_norm == "batchrenorm" or not c.target_networks:
        raise ConfigError("critic_norm / actor_norm batchrenorm and target_networks off"
                          " (CrossQ's form, which --protocol fast sets) are for the DSAC"
                          " family, sac and rac-sac;"
                          " td3/ddpg keep their target networks (--protocol sample-efficient)")


_FAMILY_CHECKS: dict[type, Callable[[Any], None]] = {
    DSACConfig: _check_dsac, SACConfig: _check_sac, TD3Config: _check_td3}


def _unread_dsac(c: DSACConfig) -> dict[str, str]:
    out = {}
    if c.variance_adjustment:
        out["fixed_bound"] = "variance_adjustment is on, so b = xi * E[sigma]"
    else:
        why = "variance_adjustment is off (b = fixed_bound, no gradient weight)"
        out.update(dict.fromkeys(("xi", "epsilon", "epsilon_omega", "critic_loss"), why))
    if c.critic_loss != "official-2025":
        out["huber_delta"] = f"critic_loss is {c.critic_loss!r}, not 'official-2025'"
    return out


def _unread_sac(c: SACConfig) -> dict[str, str]:
    out = {} if c.target_networks else {"tau": "target_networks is off (no Polyak averages)"}
    if c.ensemble_size:
        return {**out, "twin_critics": f"ensemble_size ({c.ensemble_size}) sets the critics"}
    why = "ensemble_size is 0 (plain SAC; rac-sac uses 10)"
    return {**out, **dict.fromkeys(("rac_beta_min", "rac_beta_max", "rac_act_beta"), why)}


def _unread_td3(c: TD3Config) -> dict[str, str]:
    if c.target_policy_smoothing:
        return {}
    return dict.fromkeys(("target_noise", "target_noise_clip"), "target_policy_smoothing is off")


_UNREAD: dict[type, Callable[[Any], dict[str, str]]] = {
    DSACConfig: _unread_dsac, SACConfig: _unread_sac, TD3Config: _unread_td3}


def _positive(obj, name: str) -> None:
    if not getattr(obj, name) > 0:
        raise ConfigError(f"{name} must be > 0; got {getattr(obj, name)}")


def _non_negative(obj, name: str) -> None:
    if getattr(obj, name) < 0:
        raise ConfigError(f"{name} must be >= 0; got {getattr(obj, name)}")


def _positive_int(obj, name: str) -> None:
    if getattr(obj, name) < 1:
        raise ConfigError(f"{name} must be a positive integer; got {getattr(obj, name)}")


def _in_range(lo, hi, lo_open, hi_open):
    def check(obj, name):
        v = getattr(obj, name)
        ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        if not ok:
            lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
            raise ConfigError(f"{name} must be in {lb}{lo}, {hi}{rb}; got {v}")
    return check


def _one_of(choices):
    def check(obj, name):
        if getattr(obj, name) not in choices:
            raise ConfigError(f"{name} must be one of {', '.join(choices)}; got"
                              f" {getattr(obj, name)!r}")
    return check


def _conv_layers(obj, name: str) -> None:
    """conv_channels, conv_kernels, conv_strides: positive integers, one per conv layer,
    as many of each as of conv_channels."""
    value, layers = getattr(obj, name), len(obj.conv_channels)
    if not value or any(int(c) != c or c < 1 for c in value):
        raise ConfigError(f"{name} must be positive integers, one per conv layer; got"
                          f" {list(value)}")
    if len(value) != layers:
        raise ConfigError(f"{name} has {len(value)} values but conv_channels {layers} layers:"
                          f" give one per conv layer (the paper's encoder: 6)")


#: Range checks by field name, applied to whichever of these fields a config has.
_RULES = {
    "encoder": _one_of(("separate", "shared")),
    "init_alpha_scaling": _one_of(INIT_ALPHA_SCALINGS),
    "critic_loss": _one_of(CRITIC_LOSSES),
    "critic_norm": _one_of(CRITIC_NORMS), "actor_norm": _one_of(ACTOR_NORMS),
    "critic_network": _one_of(NETWORKS), "actor_network": _one_of(NETWORKS),
    **dict.fromkeys(("critic_width", "critic_blocks", "actor_width", "actor_blocks",
                     "renorm_warmup"), _positive),
    **dict.fromkeys(("renorm_momentum", "adam_beta1"),
                    _in_range(0.0, 1.0, lo_open=False, hi_open=True)),
    **dict.fromkeys(("conv_channels", "conv_kernels", "conv_strides"), _conv_layers),
    "gamma": _in_range(0.0, 1.0, lo_open=False, hi_open=True),
    "tau": _in_range(0.0, 1.0, lo_open=True, hi_open=False),
    "gae_lambda": _in_range(0.0, 1.0, lo_open=False, hi_open=False),
    "activation": _one_of(ACTIVATIONS),
    **dict.fromkeys(("actor_lr", "critic_lr", "alpha_lr", "xi", "fixed_bound", "huber_delta",
                     "target_sample_clip", "clip_ratio", "max_kl", "cg_damping"), _positive),
    "caps_sigma": _positive,
    "actor_warmup": _non_negative,
    **dict.fromkeys(("epsilon", "epsilon_omega", "exploration_noise", "target_noise", "caps_temporal",
                     "caps_spatial",
                     "target_noise_clip", "entropy_coef", "rac_beta_min"), _non_negative),
    **dict.fromkeys(("policy_delay", "ppo_epochs", "cg_iters", "line_search_steps",
                     "value_epochs"), _positive_int),
}


def _check_types(obj) -> None:
    """Every field's value has its declared type (:func:`field_kinds`); floats are finite."""
    for name, (kind, optional) in field_kinds(type(obj)).items():
        value = getattr(obj, name)
        if value is None:
            if optional:
                continue
            raise ConfigError(f"{name} must not be null")
        if kind is tuple:
            if not isinstance(value, tuple) or not all(
                    isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{name} must be a list of integers; got {value!r}")
            continue
        if isinstance(value, bool) and kind is not bool:
            raise ConfigError(f"{name} must be of type {kind.__name__}; got a boolean")
        allowed = (int, float) if kind is float else kind
        if not isinstance(value, allowed):
            raise ConfigError(f"{name} must be of type {kind.__name__}; got"
                              f" {type(value).__name__} {value!r}")
        if kind is float and not math.isfinite(value):
            raise ConfigError(f"{name} must be finite; got {value}")


# --- explicit settings ----------------------------------------------------------------------

def _check_settings_exist(spec, settings: Mapping[str, Any]) -> None:
    """Every explicit setting must be a field the algorithm (or its trainer) reads."""
    run_names, algo_names = field_names(RunConfig), field_names(spec.config)
    unknown = sorted(set(settings) - run_names - all_algo_fields())
    renamed = [name for name in unknown if name in migrate.RENAMED_SETTINGS]
    if renamed:
        raise ConfigError(f"{renamed[0]} was replaced by {migrate.RENAMED_SETTINGS[renamed[0]]}")
    if unknown:
        raise ConfigError(
            f"unknown option(s): {', '.join(unknown)}; see `dsact train --help` for the valid ones")
    kind = "on-policy" if spec.on_policy else "off-policy"
    wrong_run = ON_POLICY_RUN_FIELDS if not spec.on_policy else OFF_POLICY_RUN_FIELDS
    for name in sorted(set(settings)):
        if name in wrong_run:
            other = "an on-policy" if not spec.on_policy else "an off-policy"
            raise ConfigError(f"{spec.name} does not read {_flag(name)}: it is {other} setting"
                              f" and {spec.name} is {kind}; remove it")
        if name not in run_names and name not in algo_names:
            users = [s.name for s in registry.ALGORITHMS.values()
                     if name in field_names(s.config)]
            raise ConfigError(f"{spec.name} does not read {_flag(name)} (a setting of"
                              f" {', '.join(users)}); remove it or choose one of those algorithms")


def _flag(name: str) -> str:
    return f"--{name.replace('_', '-')} ({name})"


def _from_mapping(cls, data: Any, where: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"config section {where!r} must be an object")
    unknown = sorted(set(data) - field_names(cls))
    if unknown:
        raise ConfigError(f"unknown key(s) in config section {where!r} for {cls.__name__}:"
                          f" {', '.join(unknown)}")
    return cls(**_tuples(data))


def _tuples(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with the tuple fields given as lists (JSON, argparse) made tuples."""
    out = dict(values)
    for name, value in values.items():
        if isinstance(value, list) and name in _TUPLE_FIELDS:
            out[name] = tuple(value)
    return out


_TUPLE_FIELDS = ("hidden_sizes", "critic_hidden_sizes", "conv_channels", "conv_kernels",
                 "conv_strides")
