"""Typed, validated configuration: the paper's hyperparameters are the defaults.

A run's :class:`Config` has two parts:

* :class:`RunConfig` -- the training protocol around the algorithm: env, budget, sampling,
  evaluation, output. Some of its fields only mean something to off-policy algorithms
  (:data:`OFF_POLICY_RUN_FIELDS`: warm-up, replay buffer, ...) or to on-policy ones
  (:data:`ON_POLICY_RUN_FIELDS`).
* one **algorithm config** per family -- :class:`DSACConfig`, :class:`SACConfig`,
  :class:`TD3Config`, :class:`PPOConfig`, :class:`TRPOConfig` -- holding exactly the fields
  that family's update reads. Which family an algo name uses is in :mod:`dsact.registry`.

Every field has a one-line docstring (the string under it); ``dsact train --help`` shows it
(:func:`field_docs`). :func:`build_config` resolves presets and explicit settings; a setting
the chosen algorithm does not read is an error that names both, so that no flag is silently
ignored. Presets (the algorithm's, the protocol's, the per-task table) fill only the fields not
given explicitly, so ``algo="dsacv1", twin_critics=True`` is DSACv1 with twin critics.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from .errors import ConfigError  # noqa: F401 - re-exported: the name many modules import


#: Training protocols of the off-policy algorithms: values they set on the run and on the
#: algorithm's config (where it has the field). ``paper`` is the authors' protocol: 20
#: environment steps and one update per iteration after 10,000 uniform-random samples, the
#: paper's learning rates and policy delay. ``sample-efficient`` learns from few env steps: one
#: update per env step after a warm-up of one minibatch (256), learning rates 3e-4, the actor and
#: temperature updated with every critic update; one setting for every task, chosen by
#: measurement (docs/benchmarks/README.md: against SB3 SAC on Pendulum-v1 and HalfCheetah-v5).
#: An algorithm's own preset wins over the protocol's (TD3 keeps its policy delay of 2).
PROTOCOL_PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(samples_per_iteration=20, updates_per_iteration=1, warmup=10_000),
    "sample-efficient": dict(samples_per_iteration=1, updates_per_iteration=1, warmup=256,
                             critic_lr=3e-4, actor_lr=3e-4, policy_delay=1),
}

CRITIC_LOSSES = ("paper", "official", "official-2025")
ACTIVATIONS = ("gelu", "relu", "tanh", "elu")

#: Version of the layout written by :meth:`Config.to_dict`. Files without it were written
#: before the per-family configs (one flat algorithm section); they still load.
CONFIG_VERSION = 2


# --- the run --------------------------------------------------------------------------------

#: Where the training envs step (``--sampler``; see dsact.ray_sampling).
SAMPLERS = ("local", "ray")
#: Where the evaluation episodes run (``--evaluator``; see dsact.ray_sampling.RayEvaluator).
EVALUATORS = ("local", "ray")


@dataclass
class RunConfig:
    """The training protocol around the algorithm."""

    env_id: str = "Pendulum-v1"
    """gymnasium env id (alias --env)"""
    env_backend: str = "gymnasium"
    """who simulates the env: gymnasium, or EnvPool's C++ envs (pip install 'dsact[envpool]';
    CarRacing 6.6x faster, one MuJoCo env slower; not the same episodes for a seed)"""
    action_repeat: int = 1
    """hold each action for this many env frames, their rewards summed (frame skip, usual for pixel tasks: 4 or 8); env steps count decisions; 1: the paper"""
    end_without_reward: int = 0
    """end an episode (a termination) after this many env frames in a row without a positive reward, as the authors' CarRacing wrapper does (100); 0: never"""
    frame_stack: int = 1
    """image observations: the last K of them stacked on the channel axis (the authors' CarRacing wrapper: 4, gray)"""
    grayscale: bool = False
    """image observations: RGB to one luminance channel (before stacking)"""
    algo: str = "dsac-t"
    """algorithm (see the list above)"""
    protocol: str = "paper"
    """off-policy training preset: paper (20 env steps and 1 update per iteration, warm-up 10000, the paper's learning rates) or sample-efficient (1 and 1, warm-up 256, learning rates 3e-4, policy delay 1)"""
    seed: int = 0
    """random seed, 0 to 2**32 - 1 (networks, exploration, minibatches, env resets)"""
    iterations: int = 1_500_000
    """total iterations of the run (off-policy: samples_per_iteration env steps and updates_per_iteration updates; on-policy: one network update)"""
    warmup: int = 10_000
    """uniform-random env steps collected before the first update"""
    samples_per_iteration: int = 20
    """env steps per iteration, split over num_envs"""
    updates_per_iteration: int = 1
    """updates per iteration, each on its own minibatch"""
    num_envs: int = 1
    """training envs stepped side by side (with --sampler ray: num_samplers unless given)"""
    buffer_size: int = 1_000_000
    """replay buffer capacity, in transitions"""
    batch_size: int = 256
    """minibatch size (on-policy: the samples of one update)"""
    reward_scale: float = 1.0
    """rewards are multiplied by this before learning; logged returns stay the env's own"""
    eval_every: int = 2_500
    """iterations between evaluations"""
    eval_episodes: int = 10
    """deterministic episodes per evaluation"""
    eval_max_steps: int = 0
    """step limit of an evaluation episode; 0: the env's own time limit, or 1000 steps for an env without one"""
    out: str = "runs"
    """directory the run directory is made in"""
    run_name: str | None = None
    """name of the run directory under --out (default: <env>_<algo>_s<seed>_<time>, made unique)"""
    progress: bool = True
    """draw a progress bar (when stderr is not a terminal: a plain line every 30 s)"""
    tensorboard: bool = True
    """write TensorBoard event files to RUN_DIR/tb"""
    checkpoint_every: int = 50_000
    """iterations between full-state checkpoints; 0: only at the end and on SIGINT/SIGTERM"""
    keep_checkpoints: int = 2
    """how many of the newest checkpoints are kept"""
    checkpoint_buffer: bool = True
    """include the replay buffer in checkpoints (needed for an exact resume)"""
    rollout_steps: int = 2000
    """env steps per batch, all envs together"""
    sampler: str = "local"
    """where the training envs step: local (this process) or ray (Ray actors, pip install 'dsact[ray]'; the learner stays here)"""
    num_samplers: int = 1
    """Ray sampler actors (--sampler ray), num_envs split evenly over them, one CPU each"""
    ray_address: str | None = None
    """Ray cluster of --sampler ray / --evaluator ray: unset starts a local one (or uses the running one), 'auto' joins this machine's, HOST:PORT a head node"""
    evaluator: str = "local"
    """where the evaluation episodes run: local (this process; training waits for them) or ray (one Ray actor, while training goes on; each evaluation's row is logged when it is back, with the figures of the iteration it evaluated)"""
    host_acting: bool = True
    """exploration actions by a numpy forward pass on the host, so env stepping overlaps the update (off: the jitted act function, one device call per step)"""
    bias_every: int = 0
    """estimate the value bias (the paper's bias table) every N iterations, at an evaluation; 0: off"""
    bias_episodes: int = 10
    """stochastic episodes per value-bias estimate"""

    def validate(self) -> "RunConfig":
        from . import registry

        _check_types(self)
        spec = registry.get(self.algo)
        if self.protocol not in PROTOCOL_PRESETS:
            raise ConfigError(
                f"unknown protocol {self.protocol!r}; choose one of {', '.join(PROTOCOL_PRESETS)}"
            )
        from .envs import ENV_BACKENDS

        if self.env_backend not in ENV_BACKENDS:
            raise ConfigError(f"env_backend must be {' or '.join(ENV_BACKENDS)}; got"
                              f" {self.env_backend!r}")
        if self.end_without_reward < 0:
            raise ConfigError(f"end_without_reward must be >= 0 (0: never); got {self.end_without_reward}")
        for name in ("action_repeat", "frame_stack", "iterations", "samples_per_iteration", "updates_per_iteration", "num_envs",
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
        if self.bias_every and spec.on_policy:
            raise ConfigError(f"{self.algo} learns no Q function, so it has no value bias;"
                              " use bias_every=0")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0; got {self.checkpoint_every}")
        if self.keep_checkpoints < 1:
            raise ConfigError(f"keep_checkpoints must be a positive integer; got {self.keep_checkpoints}")
        if self.warmup < 0:
            raise ConfigError(f"warmup must be >= 0; got {self.warmup}")
        per_env = "rollout_steps" if spec.on_policy else "samples_per_iteration"
        if getattr(self, per_env) % self.num_envs:
            fix = (f"; try {_ray_envs_suggestion(self.samples_per_iteration, self.num_samplers)}"
                   if self.sampler == "ray" else "")
            raise ConfigError(
                f"{per_env} ({getattr(self, per_env)}) must be a multiple of num_envs"
                f" ({self.num_envs}): each env steps {per_env}/num_envs times{fix}"
            )
        self._check_sampler(spec)
        if not (math.isfinite(self.reward_scale) and self.reward_scale > 0):
            raise ConfigError(f"reward_scale must be a positive finite number; got {self.reward_scale}")
        if not spec.on_policy and self.batch_size > self.buffer_size:
            raise ConfigError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size ({self.buffer_size})"
            )
        return self

    def _check_sampler(self, spec) -> None:
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"sampler must be {' or '.join(SAMPLERS)}; got {self.sampler!r}")
        if self.evaluator not in EVALUATORS:
            raise ConfigError(f"evaluator must be {' or '.join(EVALUATORS)}; got {self.evaluator!r}")
        if self.sampler == "local":
            if self.num_samplers != 1:
                raise ConfigError("num_samplers is read only with --sampler ray")
            if self.ray_address is not None and self.evaluator != "ray":
                raise ConfigError("ray_address is read only with --sampler ray or --evaluator ray")
            return
        if spec.on_policy:
            raise ConfigError(f"{self.algo} is on-policy; --sampler ray runs the off-policy"
                              " trainer's sampling only")
        if self.num_samplers < 1:
            raise ConfigError(f"num_samplers must be a positive integer; got {self.num_samplers}")
        if self.num_envs % self.num_samplers:
            raise ConfigError(
                f"num_envs ({self.num_envs}) must be a multiple of num_samplers"
                f" ({self.num_samplers}): each Ray sampler steps num_envs/num_samplers envs;"
                f" try {_ray_envs_suggestion(self.samples_per_iteration, self.num_samplers)}")
        if not self.host_acting:
            raise ConfigError("--sampler ray acts with the numpy policy on each sampler: it needs"
                              " --host-acting")


def _ray_envs_suggestion(samples: int, samplers: int) -> str:
    """Flags that make ``samplers`` Ray samplers work with ``samples`` per iteration:
    num_envs a multiple of the samplers that divides the samples, else other counts."""
    for envs in range(samplers, samples + 1, samplers):
        if samples % envs == 0:
            return f"--num-envs {envs}"
    fits = [d for d in range(2, samples + 1) if samples % d == 0][:4]
    return (f"--num-envs {samplers} --samples-per-iteration"
            f" {math.ceil(samples / samplers) * samplers}, or --num-samplers"
            f" {' or '.join(map(str, fits))} with --num-envs the same")


#: RunConfig fields only the off-policy trainer reads; only the on-policy trainer reads these.
OFF_POLICY_RUN_FIELDS = ("protocol", "warmup", "samples_per_iteration", "updates_per_iteration",
                         "buffer_size", "checkpoint_buffer", "host_acting", "bias_every",
                         "bias_episodes", "sampler", "num_samplers", "ray_address", "evaluator")
ON_POLICY_RUN_FIELDS = ("rollout_steps",)


# --- the algorithms ---------------------------------------------------------------------------
# A family's config class holds exactly the fields its update reads. Shared groups of fields
# are small base classes, so each field is declared (and documented) once.

@dataclass
class AlgoConfig:
    """What every algorithm reads; the base of the family configs."""

    gamma: float = 0.99
    """discount factor"""
    critic_lr: float = 1e-4
    """learning rate of the critics (on-policy: of the value network); Adam (0.9, 0.999)"""
    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    """hidden layer widths of every network"""
    activation: str = "gelu"
    """hidden activation: gelu (exact), relu, tanh or elu"""

    def validate(self):
        """Types, ranges and the combinations that cannot work; returns ``self``."""
        _check_types(self)
        names = {f.name for f in fields(self)}
        for name in sorted(names & set(_RULES)):
            _RULES[name](self, name)
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ConfigError(f"hidden_sizes must be positive integers; got {self.hidden_sizes}")
        if "log_std_min" in names and self.log_std_min >= self.log_std_max:
            raise ConfigError("log_std_min must be smaller than log_std_max")
        self._check()
        return self

    def _check(self) -> None:
        """Checks of one family's field combinations (overridden)."""

    def unread(self) -> dict[str, str]:
        """Fields of this config that the update does not read with the other values as they
        are, each with the reason: e.g. DSACv1 (variance_adjustment off) reads no ``xi``.
        :func:`build_config` refuses these when they are given explicitly."""
        return {}


#: The conv encoder's default channels (image observations).
CONV_CHANNELS = (8, 16, 32, 64, 128, 256)


@dataclass
class _ActorLearningRate:
    actor_lr: float = 1e-4
    """learning rate of the policy; Adam (0.9, 0.999)"""


@dataclass
class _OffPolicyFields(_ActorLearningRate, AlgoConfig):
    tau: float = 0.005
    """Polyak rate of the target networks (and of DSAC's moving averages b, omega)"""
    policy_delay: int = 2
    """critic updates per actor (and temperature and target) update"""
    twin_critics: bool = True
    """two critics; targets and the actor use the smaller value"""
    encoder: str = "separate"
    """image observations: 'separate' conv encoders per network (the authors' code) or
    'shared' (the actor reads critic 1's encoder, trained by the critic's gradient only)"""
    conv_channels: tuple[int, ...] = CONV_CHANNELS
    """image observations: channels of the six conv layers (kernels 4,3,3,3,3,3, strides
    2,2,2,2,1,1); the last is the embedding size when the image is 96x96"""


@dataclass
class _TanhGaussianPolicy:
    log_std_min: float = -20.0
    """lower clamp of the policy's log standard deviation"""
    log_std_max: float = 0.5
    """upper clamp of the policy's log standard deviation"""


#: Algorithm fields the trainer reads on the algorithm's behalf (dsact.registry.effective_algo_config:
#: the initial temperature needs the run's reward scale, which the algorithm does not see).
TRAINER_READ_ALGO_FIELDS = ("init_alpha_scaling",)

#: How the initial alpha scales with the run's reward scale c (dsact.registry.effective_algo_config).
INIT_ALPHA_SCALINGS = ("down", "follow", "fixed")
#: What the boolean ``alpha_follows_reward_scale`` it replaced meant, in those terms.
OLD_ALPHA_SWITCH = {True: "follow", False: "fixed"}


@dataclass
class _Temperature:
    alpha_lr: float = 3e-4
    """learning rate of log(alpha), the entropy temperature; Adam (0.9, 0.999)"""
    init_log_alpha: float = 0.0
    """initial log(alpha): 0 is alpha = 1, as SB3 and CleanRL start; the authors' code uses 1.0"""
    init_alpha_scaling: str = "down"
    """how the initial alpha exp(init_log_alpha) scales with the reward_scale c: down (times min(1, c): small rewards get a small alpha, the scale-1 balance; large ones keep exp(init_log_alpha), which learned better at c = 10), follow (times c), fixed (not at all, as the authors' code); nothing changes at c = 1"""
    target_entropy: float | None = None
    """entropy the temperature steers the policy to (default: -dim(A))"""


@dataclass
class DSACConfig(_Temperature, _TanhGaussianPolicy, _OffPolicyFields):
    """The DSAC family: DSAC-T, DSACv1 and the ablations (spec sections 2-6)."""

    expected_value_substitution: bool = True
    """refinement 1: the mean-related critic gradient uses the target Q-value y_q, not the sampled return y_z"""
    variance_adjustment: bool = True
    """refinement 3: clipping bound b = xi * E[sigma] and gradient weight omega as moving averages (off: b = fixed_bound, no weight)"""
    critic_loss: str = "paper"
    """variance-adjusted critic gradient: paper (eq. (8) of docs/algorithm.md), official (the authors' code: omega = m^2) or official-2025 (their revision: Huber terms, clamped per-sample weight)"""
    sequential_updates: bool = False
    """the actor's gradient sees this iteration's updated critics (off: the critics from before it, as the authors' code)"""
    xi: float = 3.0
    """b = xi * E[sigma], eq. (7)"""
    fixed_bound: float = 20.0
    """DSACv1's clipping bound b (variance adjustment off)"""
    epsilon: float = 0.1
    """epsilon in the denominators of the critic gradient, eq. (8)"""
    epsilon_omega: float = 0.1
    """epsilon_omega added to the gradient weight omega"""
    huber_delta: float = 50.0
    """delta of the Huber terms of critic_loss official-2025"""
    target_sample_clip: float = 3.0
    """the target return sample is Q + clip(noise, -c, c) * sigma"""

    def _check(self) -> None:
        if self.critic_loss not in CRITIC_LOSSES:
            raise ConfigError(
                f"critic_loss must be one of {', '.join(CRITIC_LOSSES)}; got {self.critic_loss!r}"
            )
        if self.critic_loss != "paper" and not self.variance_adjustment:
            raise ConfigError(
                f"critic_loss={self.critic_loss!r} is a variant of the variance-based adjustment;"
                " use it with variance_adjustment=True, or use critic_loss='paper'"
            )

    def unread(self) -> dict[str, str]:
        out = {}
        if self.variance_adjustment:
            out["fixed_bound"] = "variance_adjustment is on, so b = xi * E[sigma]"
        else:
            why = "variance_adjustment is off (b = fixed_bound, no gradient weight)"
            out.update(dict.fromkeys(("xi", "epsilon", "epsilon_omega", "critic_loss"), why))
        if self.critic_loss != "official-2025":
            out["huber_delta"] = f"critic_loss is {self.critic_loss!r}, not 'official-2025'"
        return out


@dataclass
class SACConfig(_Temperature, _TanhGaussianPolicy, _OffPolicyFields):
    """SAC, and RAC-SAC when ensemble_size > 0."""

    ensemble_size: int = 0
    """RAC-SAC: the number of Q functions (0: plain SAC)"""
    rac_beta_min: float = 0.0
    """RAC-SAC: beta ~ U(min, max) per sample, in the target and actor's mean - beta * std"""
    rac_beta_max: float = 1.0
    """RAC-SAC: upper end of beta's range"""
    rac_act_beta: float = 0.0
    """RAC-SAC: the beta the policy acts with"""

    def _check(self) -> None:
        if self.ensemble_size < 0 or self.ensemble_size == 1:
            raise ConfigError(f"ensemble_size must be 0 (off) or >= 2; got {self.ensemble_size}")
        if self.rac_beta_max < self.rac_beta_min:
            raise ConfigError("rac_beta_max must be >= rac_beta_min")

    def unread(self) -> dict[str, str]:
        if self.ensemble_size:
            return {"twin_critics": f"ensemble_size ({self.ensemble_size}) sets the critics"}
        why = "ensemble_size is 0 (plain SAC; rac-sac uses 10)"
        return dict.fromkeys(("rac_beta_min", "rac_beta_max", "rac_act_beta"), why)


@dataclass
class TD3Config(_OffPolicyFields):
    """TD3, and DDPG (one critic, no target smoothing, no delay)."""

    exploration_noise: float = 0.1
    """exploration: Gaussian noise of this std, in units of the action half-range"""
    target_policy_smoothing: bool = True
    """TD3's noise on the target action"""
    target_noise: float = 0.2
    """std of the target smoothing noise (action half-ranges)"""
    target_noise_clip: float = 0.5
    """the target smoothing noise is clipped to +- this (action half-ranges)"""

    def unread(self) -> dict[str, str]:
        if self.target_policy_smoothing:
            return {}
        return dict.fromkeys(("target_noise", "target_noise_clip"),
                             "target_policy_smoothing is off")


@dataclass
class _OnPolicyFields(_TanhGaussianPolicy, AlgoConfig):
    gae_lambda: float = 0.95
    """lambda of the generalised advantage estimates"""


@dataclass
class PPOConfig(_ActorLearningRate, _OnPolicyFields):
    """PPO: clipped surrogate, GAE."""

    clip_ratio: float = 0.2
    """the probability ratio is clipped to [1 - c, 1 + c]"""
    ppo_epochs: int = 10
    """passes over each batch"""
    entropy_coef: float = 0.0
    """weight of the policy entropy bonus"""


@dataclass
class TRPOConfig(_OnPolicyFields):
    """TRPO: natural gradient by conjugate gradient, KL-bounded line search, GAE."""

    max_kl: float = 0.01
    """bound on the mean KL divergence of one policy step"""
    cg_iters: int = 10
    """conjugate-gradient iterations per step"""
    cg_damping: float = 0.1
    """damping added to the Fisher-vector products"""
    line_search_steps: int = 10
    """halvings of the step the backtracking line search tries"""
    value_epochs: int = 10
    """full-batch Adam steps of the value network per batch"""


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


def _conv_channels(obj, name: str) -> None:
    value = getattr(obj, name)
    if len(value) != 6 or any(c < 1 for c in value):
        raise ConfigError(f"{name} must be six positive integers (one per conv layer); got"
                          f" {list(value)}")


#: Range checks by field name, applied to whichever of these fields a config has.
_RULES = {
    "encoder": _one_of(("separate", "shared")),
    "init_alpha_scaling": _one_of(INIT_ALPHA_SCALINGS),
    "conv_channels": _conv_channels,
    "gamma": _in_range(0.0, 1.0, lo_open=False, hi_open=True),
    "tau": _in_range(0.0, 1.0, lo_open=True, hi_open=False),
    "gae_lambda": _in_range(0.0, 1.0, lo_open=False, hi_open=False),
    "activation": _one_of(ACTIVATIONS),
    **dict.fromkeys(("actor_lr", "critic_lr", "alpha_lr", "xi", "fixed_bound", "huber_delta",
                     "target_sample_clip", "clip_ratio", "max_kl", "cg_damping"), _positive),
    **dict.fromkeys(("epsilon", "epsilon_omega", "exploration_noise", "target_noise",
                     "target_noise_clip", "entropy_coef", "rac_beta_min"), _non_negative),
    **dict.fromkeys(("policy_delay", "ppo_epochs", "cg_iters", "line_search_steps",
                     "value_epochs"), _positive_int),
}


# --- the whole config -------------------------------------------------------------------------

def _migrate_alpha_scaling(section: Mapping) -> dict:
    """An algorithm section as the current fields read it. Older files carry
    ``alpha_follows_reward_scale`` (True: alpha started at c * exp(init_log_alpha), False: at
    exp(init_log_alpha)); files older still started alpha at exp(init_log_alpha) at any
    scale. Either way the run is described as it ran."""
    section = dict(section)
    if "init_alpha_scaling" in section:
        return section
    old = section.pop("alpha_follows_reward_scale", False)
    section["init_alpha_scaling"] = OLD_ALPHA_SWITCH[old is True]
    return section


@dataclass
class Config:
    """Everything needed to rerun a training run; written to ``config.json``."""

    run: RunConfig = field(default_factory=RunConfig)
    algo: AlgoConfig = field(default_factory=DSACConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"config_version": CONFIG_VERSION, "run": dataclasses.asdict(self.run),
                "algo": dataclasses.asdict(self.algo)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Config":
        """Read a config written by :meth:`to_dict`, of this version or an older one (whose
        single algorithm section listed every family's fields: those the run's algorithm
        does not read are dropped, as they had no effect on it)."""
        from . import registry

        if not isinstance(data, Mapping) or set(data) - {"config_version", "run", "algo"}:
            raise ConfigError("a config must be an object with the keys 'run' and 'algo'")
        version = data.get("config_version", 1)
        if version not in (1, CONFIG_VERSION):
            raise ConfigError(f"config_version {version!r} is not one this dsact reads (1 or"
                              f" {CONFIG_VERSION}); it was written by a newer dsact")
        run = _from_mapping(RunConfig, data.get("run", {}), "run")
        algo_cls = registry.get(run.algo).config
        section = data.get("algo", {})
        if version == 1 and isinstance(section, Mapping):
            known = all_algo_fields()
            section = {k: v for k, v in section.items()
                       if k in _field_names(algo_cls) or k not in known}
        if isinstance(section, Mapping) and "init_alpha_scaling" in _field_names(algo_cls):
            section = _migrate_alpha_scaling(section)
        algo = _from_mapping(algo_cls, section, "algo")
        return cls(run=run.validate(), algo=algo.validate())

    def with_settings(self, **settings: Any) -> "Config":
        """This config with ``settings`` changed, under :func:`build_config`'s rules (each
        must be read by the algorithm); the algorithm itself stays."""
        from . import registry

        spec = registry.get(self.run.algo)
        if settings.get("algo", spec.name) != spec.name:
            raise ConfigError(f"this config is {spec.name}'s; the algorithm cannot be changed"
                              f" to {settings['algo']!r} (build a new config instead)")
        _check_settings_apply(spec, settings)
        settings = _tuples(settings)
        run_names = _field_names(RunConfig)
        run = dataclasses.replace(self.run, **{k: v for k, v in settings.items() if k in run_names})
        algo = dataclasses.replace(self.algo, **{k: v for k, v in settings.items()
                                                 if k not in run_names})
        config = Config(run=run.validate(), algo=algo.validate())
        _check_settings_read(spec, config.algo, settings)
        return config


def build_config(**settings: Any) -> Config:
    """Resolve presets and ``settings`` into one validated :class:`Config`.

    ``settings`` may name any field of :class:`RunConfig` or of the chosen algorithm's
    config class (``algo``, default ``dsac-t``; see :mod:`dsact.registry`). Presets (the
    algorithm's, ``protocol``'s and the per-task table's) fill only the fields not given. A
    setting the algorithm does not read is a :class:`ConfigError` naming both.
    """
    from . import registry
    from .envs.tasks import TASKS

    if settings.get("env_id") in TASKS:  # a task's name (CarRacing) stands for its env id
        settings = {**settings, "env_id": TASKS[settings["env_id"]].env_id}
    algo_name = settings.get("algo", RunConfig.algo)
    spec = registry.get(algo_name)
    _check_settings_apply(spec, settings)
    protocol = settings.get("protocol", RunConfig.protocol)
    if protocol not in PROTOCOL_PRESETS:
        raise ConfigError(
            f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOL_PRESETS)}"
        )
    run_names, algo_names = _field_names(RunConfig), _field_names(spec.config)
    resolved: dict[str, Any] = {}
    if not spec.on_policy:
        resolved.update(PROTOCOL_PRESETS[protocol])
    resolved.update(spec.preset)
    task = task_overrides(settings.get("env_id", RunConfig.env_id))
    resolved.update({k: v for k, v in task.items() if k in run_names | algo_names})
    resolved.update(settings)
    if resolved.get("sampler") == "ray" and "num_envs" not in settings:
        resolved["num_envs"] = resolved.get("num_samplers", 1)  # one env per Ray sampler
    resolved = _tuples(resolved)
    run = RunConfig(**{k: v for k, v in resolved.items() if k in run_names})
    algo = spec.config(**{k: v for k, v in resolved.items() if k in algo_names})
    config = Config(run=run.validate(), algo=algo.validate())
    _check_settings_read(spec, config.algo, settings)
    return config


#: Settings of earlier versions, and what says the same now.
_RENAMED_SETTINGS = {
    "alpha_follows_reward_scale": f"init_alpha_scaling (True: {OLD_ALPHA_SWITCH[True]!r},"
                                  f" False: {OLD_ALPHA_SWITCH[False]!r}; the default is now"
                                  " 'down', see docs/benchmarks)",
}


def _check_settings_apply(spec, settings: Mapping[str, Any]) -> None:
    """Every explicit setting must be a field the algorithm (or its trainer) reads."""
    from . import registry

    run_names, algo_names = _field_names(RunConfig), _field_names(spec.config)
    unknown = sorted(set(settings) - run_names - all_algo_fields())
    renamed = [name for name in unknown if name in _RENAMED_SETTINGS]
    if renamed:
        raise ConfigError(f"{renamed[0]} was replaced by {_RENAMED_SETTINGS[renamed[0]]}")
    if unknown:
        raise ConfigError(
            f"unknown option(s): {', '.join(unknown)}; see `dsact train --help` for the valid ones"
        )
    kind = "on-policy" if spec.on_policy else "off-policy"
    wrong_run = ON_POLICY_RUN_FIELDS if not spec.on_policy else OFF_POLICY_RUN_FIELDS
    for name in sorted(set(settings)):
        if name in wrong_run:
            other = "an on-policy" if not spec.on_policy else "an off-policy"
            raise ConfigError(f"{spec.name} does not read {_flag(name)}: it is {other} setting"
                              f" and {spec.name} is {kind}; remove it")
        if name not in run_names and name not in algo_names:
            users = [s.name for s in registry.ALGORITHMS.values()
                     if name in _field_names(s.config)]
            raise ConfigError(f"{spec.name} does not read {_flag(name)} (a setting of"
                              f" {', '.join(users)}); remove it or choose one of those algorithms")


def _check_settings_read(spec, algo: AlgoConfig, settings: Mapping[str, Any]) -> None:
    unread = algo.unread()
    for name in sorted(set(settings) & set(unread)):
        raise ConfigError(f"{spec.name} does not read {_flag(name)} here: {unread[name]};"
                          " remove it")


def _flag(name: str) -> str:
    return f"--{name.replace('_', '-')} ({name})"


def task_overrides(env_id: str) -> dict[str, Any]:
    """The per-task defaults for ``env_id`` (e.g. gamma 0.999 for any Hopper version), from
    the task table in :mod:`dsact.envs.tasks`."""
    from .envs.tasks import task_for_env
    task = task_for_env(env_id)
    return dict(task.settings) if task is not None else {}


# --- field documentation ----------------------------------------------------------------------

@functools.cache
def field_docs(cls) -> dict[str, str]:
    """``{field: its one-line docstring}`` for a config class (the string literal under each
    field, as tyro reads them), base classes included."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (e.g. a frozen install): no help text
            continue
        body = tree.body[0].body
        for node, after in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def algo_config_classes() -> list[type]:
    """The family config classes of the registered algorithms, in registry order."""
    from . import registry
    out: list[type] = []
    for spec in registry.ALGORITHMS.values():
        if spec.config not in out:
            out.append(spec.config)
    return out


def all_algo_fields() -> set[str]:
    """Every field of any registered algorithm's config."""
    return set().union(*(_field_names(c) for c in algo_config_classes()))


def _field_names(cls) -> set[str]:
    return {f.name for f in fields(cls)}


# --- helpers ----------------------------------------------------------------------------------

def _from_mapping(cls, data: Any, where: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"config section {where!r} must be an object")
    unknown = sorted(set(data) - _field_names(cls))
    if unknown:
        raise ConfigError(f"unknown key(s) in config section {where!r} for {cls.__name__}:"
                          f" {', '.join(unknown)}")
    return cls(**_tuples(data))


_TUPLE_FIELDS = ("hidden_sizes", "conv_channels")


def _tuples(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with the tuple fields given as lists (JSON, argparse) made tuples."""
    out = dict(values)
    for name in _TUPLE_FIELDS:
        if isinstance(out.get(name), list):
            out[name] = tuple(out[name])
    return out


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
