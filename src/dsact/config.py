"""Typed, validated configuration: the paper's hyperparameters are the defaults.

Two dataclasses keep the algorithm apart from the protocol that feeds it:

* :class:`AlgoConfig` -- everything the jitted update needs (spec sections 2-6).
* :class:`RunConfig`  -- the training protocol: env, budget, sampling, evaluation, output.

Presets are plain dictionaries of overrides, applied only to the fields the user did not set
explicitly, so ``--algo dsacv1 --twin-critics`` means "DSACv1, but with twin critics".
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message says what to do instead."""


# --- presets -------------------------------------------------------------------------------

#: The DSAC family: one algorithm, three switches (spec section 5).
ALGO_PRESETS: dict[str, dict[str, Any]] = {
    "dsac-t": dict(expected_value_substitution=True, twin_critics=True, variance_adjustment=True),
    "dsacv1": dict(expected_value_substitution=False, twin_critics=False, variance_adjustment=False),
    # The paper's ablations: DSAC-T without one refinement each.
    "dsac-t-no-evs": dict(expected_value_substitution=False, twin_critics=True, variance_adjustment=True),
    "dsac-t-no-twin": dict(expected_value_substitution=True, twin_critics=False, variance_adjustment=True),
    "dsac-t-no-va": dict(expected_value_substitution=True, twin_critics=True, variance_adjustment=False),
    # Baselines (issue 4): the same networks and shared hyperparameters (the paper's hyperparameter table; spec section 6).
    "sac": dict(twin_critics=True),
    "td3": dict(twin_critics=True, target_policy_smoothing=True, policy_delay=2),
    "ddpg": dict(twin_critics=False, target_policy_smoothing=False, policy_delay=1),
    "rac-sac": dict(ensemble_size=10),
    # On-policy: "sample batch 2000, replay batch 2000" (spec section 6).
    "ppo": dict(rollout_steps=2000, batch_size=2000),
    "trpo": dict(rollout_steps=2000, batch_size=2000),
}

#: Which implementation each algo name runs: one class per family, switches for the rest.
ALGO_FAMILY: dict[str, str] = {
    **{name: "dsac" for name in ("dsac-t", "dsacv1", "dsac-t-no-evs", "dsac-t-no-twin",
                                 "dsac-t-no-va")},
    "sac": "sac", "rac-sac": "sac", "td3": "td3", "ddpg": "td3", "ppo": "ppo", "trpo": "trpo",
}
ON_POLICY = ("ppo", "trpo")

#: Training protocols (issue: sample-efficient protocol). ``paper`` is the authors' protocol:
#: 20 environment steps and one update per iteration after 10,000 uniform-random samples.
#: ``sample-efficient`` is the usual SAC protocol (update-to-data ratio 1) with a 5,000-sample
#: warm-up, as CleanRL and most MuJoCo SAC set-ups use.
PROTOCOL_PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(samples_per_iteration=20, updates_per_iteration=1, warmup=10_000),
    "sample-efficient": dict(samples_per_iteration=1, updates_per_iteration=1, warmup=5_000),
}


CRITIC_LOSSES = ("paper", "official", "official-2025")


@dataclass
class AlgoConfig:
    """Hyperparameters of the DSAC family (defaults: the paper's; spec section 6)."""

    # The three refinements (spec section 5).
    expected_value_substitution: bool = True
    twin_critics: bool = True
    variance_adjustment: bool = True
    # Which variance-adjusted critic gradient: the paper's eq. (8) of docs/algorithm.md, the
    # authors' code (omega = m^2 from one moving average m of sigma), or its 2025 revision
    # (Huber terms, clamped per-sample ratio weight).
    critic_loss: str = "paper"

    gamma: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    alpha_lr: float = 3e-4
    policy_delay: int = 2
    # False (default, the authors' code): the actor's and alpha's gradients are taken with the
    # critics from before this iteration's critic step, so the two steps are independent.
    # True: the actor sees the freshly updated critics (the paper's algorithm box read
    # literally; SAC and TD3 here always work this way).
    sequential_updates: bool = False
    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    activation: str = "gelu"

    xi: float = 3.0  # b = xi * E[sigma]   (eq. (7) of docs/algorithm.md)
    fixed_bound: float = 20.0  # DSACv1's clipping bound b
    epsilon: float = 0.1  # eps in the denominators of eq. (8)
    epsilon_omega: float = 0.1  # eps_omega added to the weight omega
    huber_delta: float = 50.0  # official-2025 only
    target_sample_clip: float = 3.0  # Z = mean + clip(eps, -c, c) * std
    # The authors' code starts at log_alpha = 1 (alpha = e). We start at log_alpha = 0
    # (alpha = 1, as SB3 and CleanRL do): with Adam at lr 3e-4, log_alpha moves about 3e-4
    # per actor update, so alpha = e takes ~3,000 more actor updates to come down. Measured on
    # Pendulum-v1, seed 1, 8,000 iterations (session 1): mean of the last 5 evaluations -200.2 with 0,
    # -236.8 with 1 (README, "Choices"). Pass init_log_alpha=1.0 for the authors' setting.
    init_log_alpha: float = 0.0
    target_entropy: float | None = None  # None -> -dim(A)
    log_std_min: float = -20.0
    log_std_max: float = 0.5

    # --- baselines (issue 4); the fields above that they share keep their meaning ----------
    # TD3 / DDPG: Gaussian exploration noise N(0, (noise * half_range)^2) (spec: 0.1), TD3's
    # target policy smoothing N(0, 0.2^2) clipped to +-0.5 (Fujimoto et al. 2018), in units
    # of the action half-range. ``twin_critics`` is TD3's clipped double Q.
    exploration_noise: float = 0.1
    target_policy_smoothing: bool = True
    target_noise: float = 0.2
    target_noise_clip: float = 0.5
    # RAC-SAC (Li et al. 2023): SAC with an ensemble of ensemble_size Q functions (0 = off:
    # plain SAC); the target and the actor use mean - beta * std over the ensemble, with
    # beta ~ U(rac_beta_min, rac_beta_max) per sample, fed to actor and critics as an input
    # (UVFA); acting uses beta = rac_act_beta.
    ensemble_size: int = 0
    rac_beta_min: float = 0.0
    rac_beta_max: float = 1.0
    rac_act_beta: float = 0.0
    # PPO / TRPO (on-policy): GAE(lambda), PPO's clip ratio and epochs per batch, TRPO's
    # KL bound, conjugate-gradient iterations, damping and backtracking steps; both fit the
    # value function with value_epochs full-batch Adam steps (lr critic_lr) per batch.
    gae_lambda: float = 0.95
    clip_ratio: float = 0.2
    ppo_epochs: int = 10
    entropy_coef: float = 0.0
    max_kl: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 0.1
    line_search_steps: int = 10
    value_epochs: int = 10

    def validate(self) -> "AlgoConfig":
        _check_types(self)
        if self.critic_loss not in CRITIC_LOSSES:
            raise ConfigError(
                f"critic_loss must be one of {', '.join(CRITIC_LOSSES)}; got {self.critic_loss!r}"
            )
        if self.critic_loss != "paper" and not self.variance_adjustment:
            raise ConfigError(
                f"critic_loss={self.critic_loss!r} is a variant of the variance-based adjustment;"
                " use it with variance_adjustment=True, or use critic_loss='paper'"
            )
        _in_range(self, "gamma", 0.0, 1.0, lo_open=False, hi_open=True)
        _in_range(self, "tau", 0.0, 1.0, lo_open=True, hi_open=False)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "xi", "fixed_bound", "huber_delta",
                     "target_sample_clip"):
            _positive(self, name)
        for name in ("epsilon", "epsilon_omega"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0; got {getattr(self, name)}")
        if self.policy_delay < 1:
            raise ConfigError(f"policy_delay must be a positive integer; got {self.policy_delay}")
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ConfigError(f"hidden_sizes must be positive integers; got {self.hidden_sizes}")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(
                f"activation must be one of {', '.join(ACTIVATIONS)}; got {self.activation!r}"
            )
        if self.log_std_min >= self.log_std_max:
            raise ConfigError("log_std_min must be smaller than log_std_max")
        for name in ("exploration_noise", "target_noise", "target_noise_clip", "entropy_coef",
                     "rac_beta_min"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0; got {getattr(self, name)}")
        for name in ("clip_ratio", "max_kl", "cg_damping"):
            _positive(self, name)
        _in_range(self, "gae_lambda", 0.0, 1.0, lo_open=False, hi_open=False)
        if self.ensemble_size < 0 or self.ensemble_size == 1:
            raise ConfigError(f"ensemble_size must be 0 (off) or >= 2; got {self.ensemble_size}")
        for name in ("ppo_epochs", "cg_iters", "line_search_steps", "value_epochs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be a positive integer; got {getattr(self, name)}")
        if self.rac_beta_max < self.rac_beta_min:
            raise ConfigError("rac_beta_max must be >= rac_beta_min")
        return self


ACTIVATIONS = ("gelu", "relu", "tanh", "elu")


@dataclass
class RunConfig:
    """The training protocol around the algorithm."""

    env_id: str = "Pendulum-v1"
    algo: str = "dsac-t"
    protocol: str = "paper"
    seed: int = 0
    iterations: int = 1_500_000  # the paper's budget; `make train` uses far fewer
    warmup: int = 10_000  # uniform-random samples before the first update
    samples_per_iteration: int = 20
    updates_per_iteration: int = 1
    num_envs: int = 1
    buffer_size: int = 1_000_000
    batch_size: int = 256
    reward_scale: float = 1.0
    eval_every: int = 2_500
    eval_episodes: int = 10
    # Step limit of an evaluation episode: 0 = the env's own time limit, or 1,000 steps for
    # an env without one (an endless episode would stall the run).
    eval_max_steps: int = 0
    out: str = "runs"
    run_name: str | None = None
    progress: bool = True
    tensorboard: bool = True
    checkpoint_every: int = 50_000  # iterations between full-state checkpoints; 0 = only on signals
    keep_checkpoints: int = 2
    checkpoint_buffer: bool = True  # include the replay buffer (needed for an exact resume)
    rollout_steps: int = 2000  # on-policy algorithms only: env steps per batch (all envs)
    # Exploration actions by a numpy forward pass on the host, so env stepping overlaps the
    # device's update (off: the jitted act function, one device call per env step).
    host_acting: bool = True
    # Value-estimation bias (the paper's bias table; spec section 8) every bias_every iterations, at an evaluation
    # (so a multiple of eval_every); 0 = off. bias_episodes stochastic episodes each.
    bias_every: int = 0
    bias_episodes: int = 10

    def validate(self) -> "RunConfig":
        _check_types(self)
        if self.algo not in ALGO_PRESETS:
            raise ConfigError(f"unknown algo {self.algo!r}; choose one of {', '.join(ALGO_PRESETS)}")
        if self.protocol not in PROTOCOL_PRESETS:
            raise ConfigError(
                f"unknown protocol {self.protocol!r}; choose one of {', '.join(PROTOCOL_PRESETS)}"
            )
        for name in ("iterations", "samples_per_iteration", "updates_per_iteration", "num_envs",
                     "buffer_size", "batch_size", "eval_every", "eval_episodes", "rollout_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be a positive integer; got {getattr(self, name)}")
        check_seed(self.seed)
        if self.eval_max_steps < 0:
            raise ConfigError(f"eval_max_steps must be >= 0 (0 = the env's own limit); got"
                              f" {self.eval_max_steps}")
        if self.bias_every < 0 or self.bias_episodes < 1:
            raise ConfigError("bias_every must be >= 0 and bias_episodes >= 1")
        if self.bias_every and self.bias_every % self.eval_every:
            raise ConfigError(f"bias_every ({self.bias_every}) must be a multiple of eval_every"
                              f" ({self.eval_every}): the bias is computed at evaluations")
        if self.bias_every and self.algo in ON_POLICY:
            raise ConfigError(f"{self.algo} learns no Q function, so it has no value bias;"
                              " use bias_every=0")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0; got {self.checkpoint_every}")
        if self.keep_checkpoints < 1:
            raise ConfigError(f"keep_checkpoints must be a positive integer; got {self.keep_checkpoints}")
        if self.warmup < 0:
            raise ConfigError(f"warmup must be >= 0; got {self.warmup}")
        if self.samples_per_iteration % self.num_envs:
            raise ConfigError(
                f"samples_per_iteration ({self.samples_per_iteration}) must be a multiple of"
                f" num_envs ({self.num_envs}): each env steps samples_per_iteration/num_envs times"
            )
        if not (math.isfinite(self.reward_scale) and self.reward_scale > 0):
            raise ConfigError(f"reward_scale must be a positive finite number; got {self.reward_scale}")
        if self.batch_size > self.buffer_size:
            raise ConfigError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})"
            )
        return self


@dataclass
class Config:
    """Everything needed to rerun a training run; written to ``config.json``."""

    run: RunConfig = field(default_factory=RunConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"run": dataclasses.asdict(self.run), "algo": dataclasses.asdict(self.algo)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Config":
        if not isinstance(data, Mapping) or set(data) - {"run", "algo"}:
            raise ConfigError("a config must be an object with the keys 'run' and 'algo'")
        run = _from_mapping(RunConfig, data.get("run", {}), "run")
        algo = _from_mapping(AlgoConfig, data.get("algo", {}), "algo")
        return cls(run=run.validate(), algo=algo.validate())


def build_config(**overrides: Any) -> Config:
    """Resolve presets and overrides into one validated :class:`Config`.

    ``overrides`` may name any field of :class:`RunConfig` or :class:`AlgoConfig`. Presets
    (``algo``, ``protocol`` and the per-task table) fill only the fields not given here.
    """
    run_names = {f.name for f in fields(RunConfig)}
    algo_names = {f.name for f in fields(AlgoConfig)}
    unknown = sorted(set(overrides) - run_names - algo_names)
    if unknown:
        raise ConfigError(
            f"unknown option(s): {', '.join(unknown)}; see `dsact train --help` for the valid ones"
        )
    algo_name = overrides.get("algo", RunConfig.algo)
    protocol = overrides.get("protocol", RunConfig.protocol)
    if algo_name not in ALGO_PRESETS:
        raise ConfigError(f"unknown algo {algo_name!r}; choose one of {', '.join(ALGO_PRESETS)}")
    if protocol not in PROTOCOL_PRESETS:
        raise ConfigError(
            f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOL_PRESETS)}"
        )
    env_id = overrides.get("env_id", RunConfig.env_id)
    resolved: dict[str, Any] = {}
    resolved.update(ALGO_PRESETS[algo_name])
    resolved.update(PROTOCOL_PRESETS[protocol])
    resolved.update(task_overrides(env_id))
    resolved.update(overrides)
    if "hidden_sizes" in resolved:
        resolved["hidden_sizes"] = tuple(resolved["hidden_sizes"])
    run = RunConfig(**{k: v for k, v in resolved.items() if k in run_names})
    algo = AlgoConfig(**{k: v for k, v in resolved.items() if k in algo_names})
    return Config(run=run.validate(), algo=algo.validate())


def task_overrides(env_id: str) -> dict[str, Any]:
    """The per-task defaults for ``env_id`` (e.g. gamma 0.999 for any Hopper version), from
    the task table in :mod:`dsact.envs.tasks`."""
    from .envs.tasks import task_for_env
    task = task_for_env(env_id)
    return dict(task.settings) if task is not None else {}


# --- helpers -------------------------------------------------------------------------------

def _from_mapping(cls, data: Any, where: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"config section {where!r} must be an object")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown key(s) in config section {where!r}: {', '.join(unknown)}")
    values = dict(data)
    if "hidden_sizes" in values and isinstance(values["hidden_sizes"], list):
        values["hidden_sizes"] = tuple(values["hidden_sizes"])
    return cls(**values)


_TYPES = {"bool": (bool,), "int": (int,), "float": (int, float), "str": (str,)}


def _check_types(obj) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        kind = str(f.type)
        optional = "None" in kind
        if value is None:
            if optional:
                continue
            raise ConfigError(f"{f.name} must not be null")
        base = kind.replace(" | None", "")
        if base.startswith("tuple"):
            if not isinstance(value, tuple) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                raise ConfigError(f"{f.name} must be a list of integers; got {value!r}")
            continue
        allowed = _TYPES[base]
        if isinstance(value, bool) and base != "bool":
            raise ConfigError(f"{f.name} must be of type {base}; got a boolean")
        if not isinstance(value, allowed):
            raise ConfigError(f"{f.name} must be of type {base}; got {type(value).__name__} {value!r}")
        if base == "float" and not math.isfinite(value):
            raise ConfigError(f"{f.name} must be finite; got {value}")


MAX_SEED = 2**32 - 1


def check_seed(seed, name: str = "seed") -> int:
    """A seed must be an integer in [0, 2**32 - 1] (numpy's and gymnasium's seeds are
    non-negative; JAX's PRNGKey takes at most 64 bits)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{name} must be an integer from 0 to {MAX_SEED}; got {seed!r}")
    return seed


def _positive(obj, name: str) -> None:
    if not getattr(obj, name) > 0:
        raise ConfigError(f"{name} must be > 0; got {getattr(obj, name)}")


def _in_range(obj, name, lo, hi, lo_open, hi_open) -> None:
    v = getattr(obj, name)
    ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ConfigError(f"{name} must be in {lb}{lo}, {hi}{rb}; got {v}")
