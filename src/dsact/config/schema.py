"""The configuration's schema: dataclasses of documented fields, and nothing that checks them.

A run's :class:`Config` has two parts:

* :class:`RunConfig` -- the training protocol around the algorithm, made of typed groups
  (:data:`RUN_GROUPS`): the env, the budget, off-policy collection, on-policy collection,
  evaluation, the value-bias probe, checkpoints, output and Ray. The groups are base classes
  of one flat dataclass, so a field is ``config.run.warmup`` (and ``--warmup``, and one key of
  config.json's ``run`` section), and which algorithms read a field is the type of its group
  (:data:`OFF_POLICY_GROUPS`, :data:`ON_POLICY_GROUPS`), not a list of names.
* one **algorithm config** per family -- :class:`DSACConfig`, :class:`SACConfig`,
  :class:`TD3Config`, :class:`PPOConfig`, :class:`TRPOConfig` -- holding exactly the fields
  that family's update reads. Which family an algo name uses is in :mod:`dsact.registry`.

Every field has a one-line docstring (the string under it); ``dsact train --help`` shows it
(:func:`field_docs`). Presets, validation and reading a config back are
:mod:`dsact.config.resolve`; what older versions wrote is :mod:`dsact.runs.migrate`.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import textwrap
import types
import typing
from dataclasses import dataclass, field, fields
from typing import Any

CRITIC_LOSSES = ("paper", "official", "official-2025")
#: Normalisation in the critics' hidden layers (``--critic-norm``; see dsact.networks.mlp).
CRITIC_NORMS = ("none", "layernorm", "batchrenorm")
ACTOR_NORMS = ("none", "batchrenorm")
#: The critics' and the actor's networks (``--critic-network``, ``--actor-network``; see
#: dsact.networks.init_residual).
NETWORKS = ("mlp", "simba")
ACTIVATIONS = ("gelu", "relu", "tanh", "elu")
#: Where the training envs step (``--sampler``; see dsact.sampling.ray_samplers).
SAMPLERS = ("local", "ray", "ray-async")
#: Where the evaluation episodes run (``--evaluator``; see dsact.sampling.ray_samplers.RayEvaluator).
EVALUATORS = ("local", "ray")
#: How the value-bias estimate completes a return cut by the env's time limit (``--bias-tail``;
#: see dsact.evaluate.BiasEstimator).
BIAS_TAILS = ("rollout", "truncated")

#: Version of the layout written by :meth:`Config.to_dict`. Version 1 (one flat algorithm
#: section listing every family's fields) is read through :mod:`dsact.runs.migrate`.
CONFIG_VERSION = 2


# --- the run, in groups -----------------------------------------------------------------------

@dataclass
class EnvSettings:
    """The environment and what is done to its observations and rewards."""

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
    num_envs: int = 1
    """training envs stepped side by side (with --sampler ray: num_samplers unless given)"""
    reward_scale: float = 1.0
    """rewards are multiplied by this before learning; logged returns stay the env's own"""


@dataclass
class Budget:
    """What is trained, from which seed, for how long, on what minibatches."""

    algo: str = "dsac-t"
    """algorithm (see the list above)"""
    seed: int = 0
    """random seed, 0 to 2**32 - 1 (networks, exploration, minibatches, env resets)"""
    iterations: int = 1_500_000
    """total iterations of the run (off-policy: samples_per_iteration env steps and updates_per_iteration updates; on-policy: one network update)"""
    batch_size: int = 256
    """minibatch size (on-policy: the samples of one update)"""


@dataclass
class OffPolicyCollection:
    """How the off-policy algorithms collect and replay experience."""

    protocol: str = "paper"
    """off-policy training preset: paper (20 env steps and 1 update per iteration, warm-up 10000, the paper's learning rates, the authors' code's critic_loss official-2025 and init_log_alpha 1) or sample-efficient (1 and 1, warm-up 256, learning rates 3e-4, policy delay 1) or fast (sample-efficient's loop with CrossQ's critic: 2 x 256 ReLU, batch renormalisation, no target networks, Adam beta1 0.5, learning rates 1e-3, policy delay 3, gamma 0.99 on every task; not for td3/ddpg)"""
    warmup: int = 10_000
    """uniform-random env steps collected before the first update"""
    samples_per_iteration: int = 20
    """env steps per iteration, split over num_envs"""
    updates_per_iteration: int = 1
    """updates per iteration, each on its own minibatch"""
    buffer_size: int = 1_000_000
    """replay buffer capacity, in transitions"""
    checkpoint_buffer: bool = True
    """include the replay buffer in checkpoints (needed for an exact resume)"""
    host_acting: bool = True
    """exploration actions by a numpy forward pass on the host, so env stepping overlaps the update (off: the jitted act function, one device call per step)"""


@dataclass
class OnPolicyCollection:
    """How the on-policy algorithms collect their batches."""

    rollout_steps: int = 2000
    """env steps per batch, all envs together"""


@dataclass
class EvaluationSettings:
    """Deterministic evaluation episodes, which make the rows of progress.csv."""

    eval_every: int = 2_500
    """iterations between evaluations"""
    eval_episodes: int = 10
    """deterministic episodes per evaluation"""
    eval_max_steps: int = 0
    """step limit of an evaluation episode; 0: the env's own time limit, or 1000 steps for an env without one"""


@dataclass
class ValueBias:
    """The paper's value-bias estimate, for the algorithms that learn a Q function."""

    bias_every: int = 0
    """estimate the value bias (the paper's bias table) every N iterations, at an evaluation; 0: off"""
    bias_episodes: int = 10
    """stochastic episodes per value-bias estimate"""
    bias_tail: str = "rollout"
    """the true value of a state near the env's time limit: rollout (play each episode past the limit until the discounted rest is below 0.1%, as the critic bootstraps through it) or truncated (the return up to the limit, the authors' estimator)"""


@dataclass
class CheckpointSettings:
    """Full-state checkpoints, for an exact resume."""

    checkpoint_every: int = 50_000
    """iterations between full-state checkpoints; 0: only at the end and on SIGINT/SIGTERM"""
    keep_checkpoints: int = 2
    """how many of the newest checkpoints are kept"""


@dataclass
class OutputSettings:
    """Where the run directory goes and what is shown while training."""

    out: str = "runs"
    """directory the run directory is made in"""
    run_name: str | None = None
    """name of the run directory under --out (default: <env>_<algo>_s<seed>_<time>, made unique)"""
    progress: bool = True
    """draw a progress bar (when stderr is not a terminal: a plain line every 30 s)"""
    tensorboard: bool = True
    """write TensorBoard event files to RUN_DIR/tb"""


@dataclass
class RaySettings:
    """Sampling and evaluation on Ray actors."""

    sampler: str = "local"
    """where the training envs step: local (this process), ray (Ray actors in step with the learner, exact; pip install 'dsact[ray]') or ray-async (Ray actors stepping continuously, the learner held to the replay ratio by a rate limiter)"""
    num_samplers: int = 1
    """Ray sampler actors (--sampler ray or ray-async), num_envs split evenly over them, one CPU each"""
    ratio_tolerance: int = 2
    """--sampler ray-async: how far, in iterations, the learner's updates and the inserted env steps may drift apart; updates per env step stay updates_per_iteration / samples_per_iteration within it (at least 1)"""
    sampler_resource: str | None = None
    """a custom Ray resource each sampler actor asks one unit of, to place the samplers on the nodes that offer it (ray start --resources='{"NAME": 8}')"""
    ray_address: str | None = None
    """Ray cluster of --sampler ray / --evaluator ray: unset starts a local one (or uses the running one), 'auto' joins this machine's, HOST:PORT a head node"""
    evaluator: str = "local"
    """where the evaluation episodes run: local (this process; training waits for them) or ray (one Ray actor, while training goes on; each evaluation's row is logged when it is back, with the figures of the iteration it evaluated)"""


#: The groups of :class:`RunConfig`, in the order its fields (and ``--help``) list them.
RUN_GROUPS: tuple[type, ...] = (EnvSettings, Budget, OffPolicyCollection, OnPolicyCollection,
                                EvaluationSettings, ValueBias, CheckpointSettings,
                                OutputSettings, RaySettings)
#: The groups only off-policy algorithms read; :data:`ON_POLICY_GROUPS` only on-policy ones.
OFF_POLICY_GROUPS: tuple[type, ...] = (OffPolicyCollection, ValueBias, RaySettings)
ON_POLICY_GROUPS: tuple[type, ...] = (OnPolicyCollection,)


# The bases in reverse order: a dataclass lists the fields of its last base first.
@dataclass
class RunConfig(RaySettings, OutputSettings, CheckpointSettings, ValueBias, EvaluationSettings,
                OnPolicyCollection, OffPolicyCollection, Budget, EnvSettings):
    """The training protocol around the algorithm: every field of :data:`RUN_GROUPS`."""


def group_fields(*groups: type) -> tuple[str, ...]:
    """The field names of these :class:`RunConfig` groups, in order."""
    return tuple(f.name for g in groups for f in fields(g))


#: RunConfig fields only the off-policy trainer reads; only the on-policy trainer reads these.
OFF_POLICY_RUN_FIELDS = group_fields(*OFF_POLICY_GROUPS)
ON_POLICY_RUN_FIELDS = group_fields(*ON_POLICY_GROUPS)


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


#: The paper's conv encoder (spec section 6; 'valid' padding, :func:`dsact.networks.init_conv`):
#: the defaults of ``conv_channels``, ``conv_kernels`` and ``conv_strides``.
CONV_CHANNELS = (8, 16, 32, 64, 128, 256)
CONV_KERNELS = (4, 3, 3, 3, 3, 3)
CONV_STRIDES = (2, 2, 2, 2, 1, 1)


def conv_output_shape(obs_shape, channels, kernels=CONV_KERNELS, strides=CONV_STRIDES):
    """(height, width, channels) after the encoder's 'valid' convolutions; raises ValueError
    when the image is too small for them."""
    h, w, _ = obs_shape
    for k, s in zip(kernels, strides):
        h, w = (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise ValueError(f"images of shape {tuple(obs_shape)} are too small for the conv"
                             f" encoder (kernels {list(kernels)}, strides {list(strides)})")
    return h, w, channels[-1]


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
    actor_warmup: int = 0
    """critic updates before the actor's (and temperature's and targets') first update: the critics first learn the value of the initial policy (residual RL's burn-in, Silver et al. 2018), so a policy that starts as a good controller (actor_zero_mean on dsact/MobileRobot-v8) is not moved by an untrained critic's gradient; 0: from the first update"""
    twin_critics: bool = True
    """two critics; targets and the actor use the smaller value"""
    caps_temporal: float = 0.0
    """CAPS action smoothness (Mysore et al. 2021): weight of E ||mu(s) - mu(s')|| in the actor's loss, mu the deterministic action in action half-ranges, s' the next observation; 0: off"""
    caps_spatial: float = 0.0
    """CAPS: weight of E ||mu(s) - mu(s + noise)|| in the actor's loss, noise ~ N(0, caps_sigma^2) on each observation entry; 0: off"""
    caps_sigma: float = 0.05
    """CAPS: standard deviation of the spatial term's observation noise, in observation units (with obs_norm: in standard deviations of each entry, as the networks read them)"""
    critic_norm: str = "none"
    """normalisation in the critics' hidden layers: none (the paper), layernorm (LayerNorm with a learned scale and shift after each hidden layer's affine map, before its activation) or batchrenorm (CrossQ's batch renormalisation of the critic's input and of each hidden activation; train mode in the critic's loss, running statistics elsewhere)"""
    actor_norm: str = "none"
    """normalisation in the actor's MLP: none (the paper) or batchrenorm (as critic_norm batchrenorm, as SBX's CrossQ has its actor: train mode in the actor's loss, running statistics when acting, in the targets' next actions and in the CAPS terms; saved and exported policies have the running statistics folded into the layers, so they are plain MLPs); the DSAC family, sac and rac-sac, flat observations"""
    renorm_momentum: float = 0.99
    """--critic-norm / --actor-norm batchrenorm: momentum of the running statistics (CrossQ: 0.99)"""
    renorm_warmup: int = 100_000
    """--critic-norm / --actor-norm batchrenorm: critic updates of plain batch normalisation before the renormalisation's corrections r, d start (CrossQ: 100,000)"""
    target_networks: bool = True
    """target networks (Polyak averages) for the bootstrap; off (--no-target-networks): CrossQ's form, the next state-action pairs go through the online critic in one forward pass with the current ones (so batch renormalisation sees both), next actions from the online actor"""
    adam_beta1: float = 0.9
    """Adam's beta1 for the actor and critic optimisers (the temperature's stays 0.9; CrossQ: 0.5)"""
    critic_network: str = "mlp"
    """the critics' network: mlp (hidden_sizes; the paper) or simba (SimBa's residual network, Lee et al. 2025: a linear embedding to critic_width, critic_blocks pre-LayerNorm residual blocks with a 4x inner layer, a final LayerNorm; the actor's is actor_network)"""
    critic_hidden_sizes: tuple[int, ...] = ()
    """hidden layer widths of the critics' MLP; empty: hidden_sizes (the paper). CrossQ's critics: 2048 2048"""
    critic_width: int = 512
    """--critic-network simba: the residual stream's width (SimBa's critic: 512)"""
    critic_blocks: int = 2
    """--critic-network simba: residual blocks (SimBa's critic: 2)"""
    actor_network: str = "mlp"
    """the actor's network: mlp (hidden_sizes; the paper) or simba (SimBa's residual network as critic_network describes it, actor_width wide with actor_blocks blocks; flat observations); saved, exported (npz, ONNX) and numpy-runtime policies carry its blocks"""
    actor_width: int = 128
    """--actor-network simba: the residual stream's width (SimBa's actor: 128)"""
    actor_blocks: int = 1
    """--actor-network simba: residual blocks (SimBa's actor: 1)"""
    obs_norm: bool = False
    """normalise flat observations by their running mean and variance (over every update's batch, in the state and the checkpoint) before both networks; saved and exported policies have the statistics folded into the first layer, so they read raw observations"""
    encoder: str = "separate"
    """image observations: 'separate' conv encoders per network (the authors' code) or
    'shared' (the actor reads critic 1's encoder, trained by the critic's gradient only)"""
    conv_channels: tuple[int, ...] = CONV_CHANNELS
    """image observations: channels of the conv layers, one per layer (the paper's six: 8 16
    32 64 128 256; the last is the embedding size when the image is 96x96)"""
    conv_kernels: tuple[int, ...] = CONV_KERNELS
    """image observations: kernel size of each conv layer (the paper's: 4 3 3 3 3 3)"""
    conv_strides: tuple[int, ...] = CONV_STRIDES
    """image observations: stride of each conv layer (the paper's: 2 2 2 2 1 1); saved and exported policies carry them"""


@dataclass
class _TanhGaussianPolicy:
    log_std_min: float = -20.0
    """lower clamp of the policy's log standard deviation"""
    log_std_max: float = 0.5
    """upper clamp of the policy's log standard deviation"""
    actor_zero_mean: bool = False
    """the actor's last layer starts with zero weights and biases for the Gaussian's mean, so the untrained policy's deterministic action is the centre of the action space: on a residual task (dsact/MobileRobot-v8) the base controller's command, which learning then corrects"""


#: Algorithm fields the trainer reads on the algorithm's behalf (dsact.registry.effective_algo_config:
#: the initial temperature needs the run's reward scale, which the algorithm does not see).
TRAINER_READ_ALGO_FIELDS = ("init_alpha_scaling",)

#: How the initial alpha scales with the run's reward scale c (dsact.registry.effective_algo_config).
INIT_ALPHA_SCALINGS = ("down", "follow", "fixed")


@dataclass
class _Temperature:
    alpha_lr: float = 3e-4
    """learning rate of log(alpha), the entropy temperature; Adam (0.9, 0.999)"""
    init_log_alpha: float = 0.0
    """initial log(alpha): 0 is alpha = 1, as SB3 and CleanRL start; the authors' code uses 1.0, which --protocol paper sets"""
    init_alpha_scaling: str = "down"
    """how the initial alpha exp(init_log_alpha) scales with the reward_scale c: down (times min(1, c): small rewards get a small alpha, the scale-1 balance; large ones keep exp(init_log_alpha), which learned better at c = 10), follow (times c), fixed (not at all, as the authors' code); nothing changes at c = 1"""
    target_entropy: float | None = None
    """entropy the temperature steers the policy to (default: -dim(A) for a continuous action box, 0.5 log n for n discrete actions)"""


@dataclass
class DSACConfig(_Temperature, _TanhGaussianPolicy, _OffPolicyFields):
    """The DSAC family: DSAC-T, DSACv1 and the ablations (spec sections 2-6)."""

    expected_value_substitution: bool = True
    """refinement 1: the mean-related critic gradient uses the target Q-value y_q, not the sampled return y_z"""
    variance_adjustment: bool = True
    """refinement 3: clipping bound b = xi * E[sigma] and gradient weight omega as moving averages (off: b = fixed_bound, no weight)"""
    critic_loss: str = "paper"
    """variance-adjusted critic gradient: paper (eq. (8) of docs/algorithm.md), official (the authors' earlier code: omega = m^2) or official-2025 (their current code: Huber terms, clamped per-sample weight; --protocol paper sets it)"""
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
    risk_lambda: float = 0.0
    """risk-sensitive actor: it maximises min_i (Q_i - risk_lambda * sigma_i) of the learned return distribution; 0 is the mean (the paper), > 0 cautious (the Gaussian CVaR at level beta is risk_lambda = phi(Phi^-1(beta)) / beta, dsact.algos.dsac.cvar_lambda), < 0 seeking"""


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


# --- the whole config -------------------------------------------------------------------------

@dataclass
class Config:
    """Everything needed to rerun a training run; written to ``config.json`` (read back by
    :func:`dsact.config.config_from_dict`)."""

    run: RunConfig = field(default_factory=RunConfig)
    algo: AlgoConfig = field(default_factory=DSACConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"config_version": CONFIG_VERSION, "run": dataclasses.asdict(self.run),
                "algo": dataclasses.asdict(self.algo)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


# --- what the schema says about itself ------------------------------------------------------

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


@functools.cache
def field_kinds(cls) -> dict[str, tuple[type, bool]]:
    """``{field: (kind, optional)}`` from the class's type hints: kind is ``bool``, ``int``,
    ``float``, ``str`` or ``tuple`` (a tuple of ints); optional when ``None`` is allowed. The
    validation (:mod:`dsact.config.resolve`) and the CLI's flags read the types here."""
    out = {}
    for name, hint in typing.get_type_hints(cls).items():
        args = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        optional = type(None) in args
        (kind,) = [a for a in args if a is not type(None)]
        out[name] = (typing.get_origin(kind) or kind, optional)
    return out


def field_names(cls) -> set[str]:
    """The field names of a config class."""
    return {f.name for f in fields(cls)}
