"""The algorithm registry: every algorithm is declared here once, and only here.

An entry names the algorithm, the class that implements it, its config class, its preset (the
values it sets on that config, and on the run where it needs to), whether it learns on-policy,
and the trainer that runs it. The CLI's choices and help, the presets, the benchmarks, the
suite and the API all read this table. Adding an algorithm is one entry here plus its module
(and its config class in :mod:`dsact.config` if no existing family fits).

Classes are named as ``"module:Class"`` strings and imported on first use: the algorithm
classes so that reading a config (or ``dsact train --help``) does not import JAX, the config
classes so that this table sits below the configuration that reads it (:mod:`dsact.config`
validates a run against its algorithm's entry; nothing here imports it back).
"""

from __future__ import annotations

import functools
import importlib
import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from .errors import ConfigError

OFF_POLICY_TRAINER = "dsact.training.offpolicy:Trainer"
ON_POLICY_TRAINER = "dsact.training.onpolicy:OnPolicyTrainer"


@dataclass(frozen=True)
class AlgoSpec:
    """One registered algorithm."""

    name: str
    """the ``--algo`` name"""
    algorithm: str
    """the implementing class, ``"module:Class"``; one class may serve several names"""
    config_class: str
    """its config class (the family's fields), ``"module:Class"``"""
    preset: Mapping[str, Any] = field(default_factory=dict)
    """values this algorithm sets, on its config or the run; explicit settings override them"""
    on_policy: bool = False
    """learns from the current policy's batches (no replay buffer)"""
    trainer: str = OFF_POLICY_TRAINER
    """the trainer class that runs it, ``"module:Class"``"""
    summary: str = ""
    """one line for ``--help``"""
    images: bool = True
    """takes image observations (through the conv encoder)"""
    discrete: str = ""
    """the class that implements it on a Discrete action space (a categorical policy),
    ``"module:Class"``; empty: continuous action boxes only"""

    @property
    def family(self) -> str:
        """The implementation's short name (``dsac``, ``sac``, ``td3``, ``ppo``, ``trpo``)."""
        return self.algorithm.rsplit(":", 1)[1].lower()

    @property
    def config(self) -> type:
        """The config class (:class:`dsact.config.DSACConfig`, ...)."""
        return _load(self.config_class)

    def check_discrete(self, n_actions: int) -> None:
        """A :class:`ConfigError` naming the algorithms that have a categorical form, if this
        one has none and the env's actions are Discrete (``n_actions`` > 0)."""
        if n_actions and not self.discrete:
            raise ConfigError(
                f"{self.name} acts in a continuous action box; this env's actions are Discrete"
                f" ({n_actions}): use {', '.join(names(discrete=True))}")

    def algorithm_class(self, n_actions: int = 0):
        """The implementing class: for a Discrete action space of ``n_actions`` (> 0), the
        categorical one (:meth:`check_discrete`)."""
        if not n_actions:
            return _load(self.algorithm)
        self.check_discrete(n_actions)
        return _load(self.discrete)

    def trainer_class(self):
        return _load(self.trainer)


def _dsac(name: str, evs: bool, twin: bool, va: bool, summary: str) -> AlgoSpec:
    # without the variance adjustment there is one critic loss, the paper's (eq. (8), eps 0)
    return AlgoSpec(name, "dsact.algos.dsac:DSAC", "dsact.config.schema:DSACConfig",
                    dict(expected_value_substitution=evs, twin_critics=twin,
                         variance_adjustment=va, **({} if va else {"critic_loss": "paper"})),
                    summary=summary, discrete="dsact.algos.discrete:DiscreteDSAC")


_ON_POLICY_BATCH = dict(rollout_steps=2000, batch_size=2000)  # spec section 6: "sample batch
# 2000, replay batch 2000"

ALGORITHMS: dict[str, AlgoSpec] = {s.name: s for s in [
    # The DSAC family (spec section 5): one algorithm, three switches.
    _dsac("dsac-t", True, True, True, "DSAC-T (DSACv2): the three refinements"),
    _dsac("dsacv1", False, False, False, "DSACv1: one distribution, sampled-return mean "
          "gradient, fixed clipping bound 20"),
    _dsac("dsac-t-no-evs", False, True, True, "ablation: DSAC-T without expected value substitution"),
    _dsac("dsac-t-no-twin", True, False, True, "ablation: DSAC-T without twin value distributions"),
    _dsac("dsac-t-no-va", True, True, False, "ablation: DSAC-T without the variance-based adjustment"),
    # Baselines: the same networks and shared hyperparameters (spec section 6).
    AlgoSpec("sac", "dsact.algos.sac:SAC", "dsact.config.schema:SACConfig", dict(twin_critics=True),
             summary="SAC: twin Q, automatic temperature",
             discrete="dsact.algos.discrete:DiscreteSAC"),
    AlgoSpec("rac-sac", "dsact.algos.sac:SAC", "dsact.config.schema:SACConfig", dict(ensemble_size=10),
             summary="RAC-SAC: SAC with 10 Q functions and mean - beta * std", images=False),
    AlgoSpec("td3", "dsact.algos.td3:TD3", "dsact.config.schema:TD3Config",
             dict(twin_critics=True, target_policy_smoothing=True, policy_delay=2),
             summary="TD3: clipped double Q, target smoothing, delayed actor"),
    AlgoSpec("ddpg", "dsact.algos.td3:TD3", "dsact.config.schema:TD3Config",
             dict(twin_critics=False, target_policy_smoothing=False, policy_delay=1),
             summary="DDPG: one critic, deterministic policy"),
    AlgoSpec("ppo", "dsact.algos.onpolicy:PPO", "dsact.config.schema:PPOConfig", _ON_POLICY_BATCH, on_policy=True,
             trainer=ON_POLICY_TRAINER, summary="PPO: clipped surrogate, GAE", images=False),
    AlgoSpec("trpo", "dsact.algos.onpolicy:TRPO", "dsact.config.schema:TRPOConfig", _ON_POLICY_BATCH, on_policy=True,
             trainer=ON_POLICY_TRAINER, summary="TRPO: natural gradient, KL line search, GAE",
             images=False),
]}


def get(name: str) -> AlgoSpec:
    """The entry of ``name``, or a :class:`ConfigError` listing the choices."""
    spec = ALGORITHMS.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ConfigError(f"unknown algo {name!r}; choose one of {', '.join(ALGORITHMS)}")
    return spec


def names(on_policy: bool | None = None, discrete: bool = False) -> list[str]:
    """Registered names, optionally only the on-policy (True) or off-policy (False) ones;
    ``discrete``: only those with a form for Discrete action spaces."""
    return [n for n, s in ALGORITHMS.items()
            if (on_policy is None or s.on_policy == on_policy) and (s.discrete or not discrete)]


#: what every algorithm's settings must pass against the observations before it is built
OBSERVATION_CHECK = "dsact.config.resolve:check_for_observations"


def make_algorithm(name: str, cfg, obs_dim: int, act_low, act_high, n_actions: int = 0):
    """An instance of algorithm ``name`` with config ``cfg`` for this env's shapes:
    ``act_low``/``act_high`` of a continuous box, or ``n_actions`` > 0 for a Discrete space
    (then the algorithm's categorical form, built as ``(cfg, obs_dim, n_actions)``). The
    settings are checked against the observations first
    (:func:`~dsact.config.resolve.check_for_observations`), as ``dsact train`` checks them,
    whoever builds the algorithm (``Policy.load``, ``DSACT.load``, a benchmark); named by
    its path, as everything above the table is."""
    spec = get(name)
    if not isinstance(cfg, spec.config):
        raise ConfigError(f"{name} takes a {spec.config.__name__}, not a {type(cfg).__name__}")
    _load(OBSERVATION_CHECK)(name, cfg, obs_dim)
    if n_actions:
        return spec.algorithm_class(n_actions)(cfg, obs_dim, int(n_actions))
    return spec.algorithm_class()(cfg, obs_dim, act_low, act_high)


def algorithm_for_run(config, spec):
    """The algorithm ``config.run.algo`` names, for an env of ``spec``
    (:class:`dsact.envs.EnvSpec`: images pass their shape, flat observations their size), with
    the algorithm settings the run adjusts (:func:`effective_algo_config`)."""
    obs = spec.obs_shape if len(spec.obs_shape) > 1 else spec.obs_dim
    return make_algorithm(config.run.algo, effective_algo_config(config), obs, spec.act_low,
                          spec.act_high, spec.n_actions)


def effective_algo_config(config):
    """``config.algo`` as the update uses it: the initial log(alpha) is ``init_log_alpha`` plus
    log(c) (``init_alpha_scaling`` follow), log(min(1, c)) (down, the default) or nothing
    (fixed), for the run's reward scale c. Rewards scaled by c scale Q by c, and alpha's own
    loss does not depend on c, so an entropy bonus that starts at alpha = 1 outweighs rewards
    of scale 0.01 for thousands of updates (docs/benchmarks: Pendulum-v1 and HalfCheetah-v5
    do not learn); starting at c keeps the scale-1 balance. At c = 10 starting at c learned
    worse than starting at 1 on both tasks, hence 'down'."""
    algo = config.algo
    scaling, c = getattr(algo, "init_alpha_scaling", "fixed"), config.run.reward_scale
    factor = {"follow": c, "down": min(1.0, c)}.get(scaling, 1.0)
    if factor != 1.0:
        algo = replace(algo, init_log_alpha=algo.init_log_alpha + math.log(factor))
    return algo


@functools.cache
def _load(target: str):
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
