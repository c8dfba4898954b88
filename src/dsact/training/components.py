"""The parts a trainer is built from, made from a resolved config: the env factories, the
replay buffer (with its memory check), the warm-up's size."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ..envs import evaluation_copy, index_actions, make_run_env
from ..errors import ConfigError
from ..sampling.replay import FrameReplayBuffer, ReplayBuffer, replay_memory_bytes
from .session import say


def env_factories(rc, env: gym.Env | None, eval_env: gym.Env | None):
    """Factories for the training envs and the evaluation envs: from the env id, or the user's
    env instance (evaluated on ``eval_env``, else on copies that read its observation
    statistics: :func:`dsact.envs.evaluation_copy`); a Discrete env instance is stepped
    through :class:`dsact.envs.IndexAction`, as the envs made from an id are."""
    if env is None:
        make_run_env(rc).close()  # fail early, with a clear message, on an unknown id
        return ([lambda: make_run_env(rc) for _ in range(rc.num_envs)],
                [lambda: make_run_env(rc) for _ in range(rc.eval_episodes)])
    train = index_actions(env)
    if eval_env is not None:  # the user's eval env plays the K episodes in turn
        evaluation = index_actions(eval_env)
        return [lambda: train], [lambda: evaluation]
    # the evaluator makes its envs while the trainer is built: a copy that cannot be made is
    # refused before the run directory is claimed
    return [lambda: train], [lambda: index_actions(evaluation_copy(env))
                             for _ in range(rc.eval_episodes)]


def make_replay_buffer(rc, spec):
    """The replay buffer for a run of these settings on an env of ``spec``: frames stored
    once for images (:class:`~dsact.sampling.replay.FrameReplayBuffer`). Its full size is stated, and a
    buffer that would not fit in memory is refused now rather than after hours of training."""
    obs_dtype = np.dtype(spec.obs_dtype)
    image = len(spec.obs_shape) == 3
    fields = {
        "obs": (spec.obs_shape, obs_dtype), "action": ((spec.act_dim,), np.float32),
        "reward": ((), np.float32), "next_obs": (spec.obs_shape, obs_dtype),
        "terminated": ((), np.float32)}
    need = replay_memory_bytes(rc.buffer_size, spec.obs_shape, obs_dtype, spec.act_dim, image)
    have = available_memory_bytes()
    if have is not None and need > 0.9 * have:
        raise ConfigError(
            f"a full replay buffer of {rc.buffer_size:,} transitions needs"
            f" {need / 2**30:.1f} GiB; this machine has {have / 2**30:.1f} GiB available:"
            f" lower --buffer-size (at most about {int(0.9 * have / need * rc.buffer_size):,})")
    if image or need > 2**30:
        say(f"dsact: the replay buffer will hold up to {need / 2**30:.2f} GiB"
            f" ({rc.buffer_size:,} transitions"
            + (", each frame stored once)" if image else ")")
            + (f"; {have / 2**30:.1f} GiB available" if have is not None else ""))
    if image:
        return FrameReplayBuffer(rc.buffer_size, fields, stride=rc.num_envs)
    return ReplayBuffer(rc.buffer_size, fields)


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux); None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def warmup_env_steps(rc, random_warmup: bool = True, held: int = 0) -> int:
    """Env steps a warm-up collects before the first update when the buffer holds ``held``:
    ``warmup`` uniform-random samples raised to one minibatch (``batch_size``), or, without
    ``random_warmup`` (after ``DSACT.load``), one minibatch from the policy; in whole steps
    of all ``num_envs`` envs."""
    need = (max(rc.warmup, rc.batch_size) if random_warmup else rc.batch_size) - held
    return math.ceil(max(need, 0) / rc.num_envs) * rc.num_envs


def check_env_step_budget(rc, env_steps: int, random_warmup: bool = True,
                          warm: int | None = None) -> None:
    """Refuse a ``total_timesteps`` smaller than the warm-up still to come (``warm``, by
    default that of a new run): it would silently collect several times what was asked."""
    warm = warmup_env_steps(rc, random_warmup) if warm is None else warm
    if env_steps < warm:
        raise ConfigError(
            f"total_timesteps={env_steps:,} is less than the {warm:,} env steps of warm-up still"
            f" to come (warmup={rc.warmup:,}, protocol {rc.protocol}, batch_size {rc.batch_size})"
            f" before the first update; ask for at least {warm:,}, or set a smaller warmup= (at"
            f" least batch_size, {rc.batch_size})")
