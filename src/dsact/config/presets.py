"""The presets: every value dsact fills in that a run did not give, and the order they apply in.

A run's settings resolve in layers; each fills only the fields that the layers above it leave:

1. the settings given (flags, keyword arguments): these always win;
2. the task's (:data:`TASK_PRESETS`: the paper's per-task values, e.g. Hopper's gamma 0.999),
   except the fields the protocol keeps as its own (:data:`PROTOCOL_OVER_TASK`);
3. the algorithm's (its entry in :mod:`dsact.registry`: what makes it that algorithm, e.g.
   DSAC-T's three switches, TD3's policy delay of 2, the on-policy batch sizes);
4. the protocol's (:data:`PROTOCOL_PRESETS`), for the off-policy algorithms;
5. the config classes' defaults (:mod:`dsact.config.schema`: the paper's hyperparameters).

:func:`layers` returns 2-4 for one run; :func:`dsact.config.build_config` applies them.
"""

from __future__ import annotations

from typing import Any, Mapping

#: Training protocols of the off-policy algorithms: values they set on the run and on the
#: algorithm's config (where it has the field). ``paper`` is the authors' protocol: 20
#: environment steps and one update per iteration after 10,000 uniform-random samples, the
#: paper's learning rates and policy delay, and the authors' code's critic loss
#: (``official-2025``) and initial temperature (log alpha 1, as their SAC's): with these
#: dsact's curve tracks the authors' code's per iteration, where the paper's text (``paper``
#: loss, log alpha 0) stalled (docs/benchmarks/authors.md, "The paper protocol against the
#: authors' code"). ``sample-efficient`` learns from few env steps: one
#: update per env step after a warm-up of one minibatch (256), learning rates 3e-4, the actor and
#: temperature updated with every critic update; one setting for every task, chosen by
#: measurement (docs/benchmarks/sample-efficient.md: against SB3 SAC on Pendulum-v1 and HalfCheetah-v5).
#: ``fast`` is sample-efficient's loop with CrossQ's critic (Bhatt et al., 2024) and its
#: settings: 2 x 256 ReLU networks, batch renormalisation in the critics, no target networks,
#: Adam beta1 0.5, learning rates 1e-3, the actor updated every third critic update, gamma 0.99
#: on every task (:data:`PROTOCOL_OVER_TASK`); chosen by
#: measurement against the other variants and SBX's CrossQ (docs/benchmarks/fast.md, "The fast
#: preset"), for the DSAC family, SAC and RAC-SAC (TD3/DDPG keep their target networks).
#: An algorithm's own preset wins over the protocol's (TD3 keeps its policy delay of 2).
PROTOCOL_PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(samples_per_iteration=20, updates_per_iteration=1, warmup=10_000,
                  critic_loss="official-2025", init_log_alpha=1.0),
    "sample-efficient": dict(samples_per_iteration=1, updates_per_iteration=1, warmup=256,
                             critic_lr=3e-4, actor_lr=3e-4, policy_delay=1),
    "fast": dict(samples_per_iteration=1, updates_per_iteration=1, warmup=256,
                 critic_lr=1e-3, actor_lr=1e-3, policy_delay=3, hidden_sizes=(256, 256),
                 activation="relu", critic_norm="batchrenorm", target_networks=False,
                 adam_beta1=0.5, gamma=0.99),
}

#: The task presets a protocol replaces with its own. ``fast`` keeps its discount of 0.99
#: on Hopper, where the task table holds the paper protocol's 0.999: with 0.999 ``fast`` stands
#: at the survival bonus (~1,000) to 100k env steps, with 0.99 it hops to 3,168-3,291
#: (docs/benchmarks/mujoco-100k.md, "Hopper's stand-still").
PROTOCOL_OVER_TASK: dict[str, frozenset[str]] = {"fast": frozenset({"gamma"})}

#: The MinAtar tasks' networks (their presets): the MinAtar paper's encoder, one 3 x 3 conv
#: of 16 channels at stride 1 (Young and Tian 2019), then 2 x 128 (its DQN: one layer of 128),
#: on batches of 128. Its 8 x 8 x 16 = 1,024 features make the first layer the update's
#: largest: the fast update at 2 x 256 and batch 256 takes 90 ms on one core of the 2-core
#: AMD EPYC, at 2 x 128 and batch 128 23 ms (the flat 400-value grid at 2 x 256, batch 256: 25).
MINATAR_ENCODER = {"conv_channels": (16,), "conv_kernels": (3,), "conv_strides": (1,),
                   "hidden_sizes": (128, 128), "batch_size": 128}

#: Per-task values that differ from the defaults, by the task's name in
#: :data:`dsact.envs.tasks.TASKS` (any version of its env id: ``Hopper-v4`` and ``Hopper-v5``).
TASK_PRESETS: dict[str, dict[str, Any]] = {
    "Hopper": {"gamma": 0.999},  # the paper's protocol table
    # the official script's buffer, samples per iteration and budget
    "CarRacing": {"buffer_size": 200_000, "samples_per_iteration": 8, "iterations": 500_000},
    # the env truncates at its own time limit (32 s = 1,607 steps on the 6 m path), which its
    # registration does not declare; without this, evaluation would cut at 1,000
    "MobileRobot": {"eval_max_steps": 2_000},
    # budgets in iterations (env steps under the sample-efficient and fast protocols): those
    # of the RL Zoo's tuned QR-DQN for the task (docs/benchmarks/discrete.md)
    "CartPole": {"iterations": 50_000},
    # Acrobot pays -1 per step until the goal. With alpha starting at 1 the entropy bonus (up
    # to log 3 = 1.1 per step) outweighs it, the soft return grows with the episode and the
    # policy learns not to reach the goal (-500 to 30k env steps); from 0.1 it swings up
    # within a few thousand (docs/benchmarks/discrete.md)
    "Acrobot": {"iterations": 100_000, "init_log_alpha": -2.3},
    "LunarLander": {"iterations": 100_000},
    # MinAtar's 10 x 10 grids through the MinAtar paper's network (MINATAR_ENCODER)
    **{f"MinAtar-{game}": {"iterations": 100_000, **MINATAR_ENCODER}
       for game in ("Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders")},
}


def layers(algo_preset: Mapping[str, Any], on_policy: bool, protocol: str,
           task: str | None) -> list[tuple[str, dict[str, Any]]]:
    """The preset layers of one run, lowest first (a later layer wins over an earlier one):
    the protocol's (off-policy algorithms only), the algorithm's ``algo_preset``, the task's
    less what the protocol keeps."""
    task_values = {k: v for k, v in TASK_PRESETS.get(task, {}).items()
                   if k not in PROTOCOL_OVER_TASK.get(protocol, ())}
    return [("protocol", {} if on_policy else dict(PROTOCOL_PRESETS[protocol])),
            ("algorithm", dict(algo_preset)), ("task", task_values)]
