"""Typed, validated configuration: the paper's hyperparameters are the defaults.

:mod:`~dsact.config.schema` holds the dataclasses (:class:`RunConfig` in typed groups, one
config class per algorithm family, :class:`Config`) and nothing that checks them;
:mod:`~dsact.config.presets` holds the presets (the protocols', the tasks') and the order
every layer applies in; :mod:`~dsact.config.resolve` turns settings into a validated config
(applying the presets, reading config.json back) and holds every check. This package
re-exports them::

    from dsact.config import build_config
    config = build_config(algo="dsac-t", env_id="Hopper-v5", protocol="sample-efficient")
"""

from ..errors import ConfigError
from .presets import PROTOCOL_OVER_TASK, PROTOCOL_PRESETS, TASK_PRESETS
from .resolve import (MAX_SEED, algo_config_classes, all_algo_fields,
                      build_config, check_algo, check_run, check_seed, config_from_dict,
                      task_overrides, unread, validate, with_settings)
from .schema import (ACTIVATIONS, BIAS_TAILS, CONFIG_VERSION, CONV_CHANNELS, CRITIC_LOSSES,
                     NETWORKS, CRITIC_NORMS, ACTOR_NORMS, EVALUATORS, INIT_ALPHA_SCALINGS,
                     OFF_POLICY_GROUPS, OFF_POLICY_RUN_FIELDS, ON_POLICY_GROUPS,
                     ON_POLICY_RUN_FIELDS, RUN_GROUPS, SAMPLERS, TRAINER_READ_ALGO_FIELDS,
                     AlgoConfig, Budget, CheckpointSettings, Config, DSACConfig, EnvSettings,
                     EvaluationSettings, OffPolicyCollection, OnPolicyCollection, OutputSettings,
                     PPOConfig, RaySettings, RunConfig, SACConfig, TD3Config, TRPOConfig,
                     ValueBias, field_docs, field_kinds, field_names, group_fields)

__all__ = [
    "ConfigError", "MAX_SEED", "PROTOCOL_OVER_TASK", "PROTOCOL_PRESETS", "TASK_PRESETS",
    "algo_config_classes", "all_algo_fields",
    "build_config", "check_algo", "check_run", "check_seed", "config_from_dict",
    "task_overrides", "unread", "validate", "with_settings", "ACTIVATIONS", "CONFIG_VERSION",
    "BIAS_TAILS", "CONV_CHANNELS", "CRITIC_LOSSES", "NETWORKS", "CRITIC_NORMS", "ACTOR_NORMS",
    "EVALUATORS", "INIT_ALPHA_SCALINGS",
    "OFF_POLICY_GROUPS", "OFF_POLICY_RUN_FIELDS", "ON_POLICY_GROUPS", "ON_POLICY_RUN_FIELDS",
    "RUN_GROUPS",
    "SAMPLERS", "TRAINER_READ_ALGO_FIELDS", "AlgoConfig", "Budget", "CheckpointSettings",
    "Config", "DSACConfig", "EnvSettings", "EvaluationSettings", "OffPolicyCollection",
    "OnPolicyCollection", "OutputSettings", "PPOConfig", "RaySettings", "RunConfig",
    "SACConfig", "TD3Config", "TRPOConfig", "ValueBias", "field_docs", "field_kinds",
    "field_names", "group_fields",
]
