"""Samplers: own the training env(s) and the current observations; produce transitions.

The protocol every sampler follows (so EnvPool or Ray samplers can replace this one):
``collect(steps_per_env, policy) -> dict of arrays`` with fields obs, action, reward,
next_obs, terminated (leading axis steps_per_env * num_envs), plus ``env_steps`` and
``pop_episode_returns()`` for logging. The off-policy trainer's policies are
:class:`HostPolicy` / :class:`UniformPolicy` objects, so that a remote sampler
(:mod:`dsact.sampling.ray_samplers`) can run them elsewhere with the random numbers drawn here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from ..envs import EnvError, check_finite_obs


class NonFiniteActionError(RuntimeError):
    """The policy produced a NaN/Inf action: the learner diverged (the env is not to blame)."""


@dataclass
class HostPolicy:
    """The exploration policy of host acting: ``act(params, obs, rng)`` (the algorithm's
    ``host_act``, which draws its noise with one ``rng.standard_normal((n, act_dim),
    float32)`` per call) on numpy ``params``."""

    act: Callable[[Any, np.ndarray, Any], np.ndarray]
    params: Any
    rng: np.random.Generator
    act_dim: int

    def __call__(self, obs):
        return self.act(self.params, np.asarray(obs, np.float32), self.rng)

    def draw_noise(self, n: int) -> np.ndarray:
        """The noise one call on ``n`` observations would draw (a remote sampler's share)."""
        return self.rng.standard_normal((n, self.act_dim), np.float32)


@dataclass
class UniformPolicy:
    """The warm-up's uniform-random actions in [low, high]; ``discrete``: action indices,
    each of low..high equally likely."""

    low: np.ndarray
    high: np.ndarray
    rng: np.random.Generator
    discrete: bool = False

    def __call__(self, obs):
        return self.draw(len(obs))

    def draw(self, n: int) -> np.ndarray:
        shape = (n, len(self.low))
        if self.discrete:
            low, high = self.low.astype(np.int64), self.high.astype(np.int64)
            return self.rng.integers(low, high + 1, size=shape).astype(np.float32)
        return self.rng.uniform(self.low, self.high, size=shape).astype(np.float32)


class SingleEnv:
    """One env behind the slice of ``SyncVectorEnv``'s interface the sampler uses (batched
    reset/step, same-step autoreset with ``info["final_obs"]``), without its per-step
    bookkeeping: the paper's protocol steps one env, and at Humanoid the vector wrapper cost
    about 18% of the env's step time. Same seeds and resets, so the same transitions."""

    def __init__(self, env_fn: Callable[[], gym.Env]):
        self.env = env_fn()
        self._dtype = self.env.observation_space.dtype

    def _batch(self, obs):
        return np.asarray(obs, dtype=self._dtype)[None]

    def reset(self, seed=None):
        obs, info = self.env.reset(seed=None if seed is None else seed[0])
        return self._batch(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action[0])
        info = {}
        if terminated or truncated:
            info = {"final_obs": self._batch(obs)}
            obs, _ = self.env.reset()
        return (self._batch(obs), np.array([reward], np.float64), np.array([terminated]),
                np.array([truncated]), info)

    def close(self):
        self.env.close()


class EpisodeCounters:
    """What every sampler counts for the log and the checkpoint: env steps done and the
    returns of training episodes finished but not yet logged."""

    env_steps: int = 0
    _finished: list[float]
    #: the sampler's own columns in each logged row (:meth:`pop_row_metrics`)
    row_metric_names: tuple[str, ...] = ()

    def pop_row_metrics(self) -> dict[str, float]:
        """The sampler's figures for the row being logged (none for a local sampler)."""
        return {}

    def state_dict(self) -> dict:
        """The counters a checkpoint keeps (JSON-able): env steps done and the returns of
        episodes finished but not yet logged."""
        return {"env_steps": self.env_steps, "finished_returns": list(self._finished)}

    def load_state_dict(self, state: dict) -> None:
        self.env_steps = int(state["env_steps"])
        self._finished = [float(x) for x in state["finished_returns"]]

    def pop_episode_returns(self) -> list[float]:
        """Unscaled returns of the training episodes finished since the last call."""
        done, self._finished = self._finished, []
        return done


class VectorSampler(EpisodeCounters):
    """N gymnasium envs in a ``SyncVectorEnv`` with same-step autoreset (one env: a
    :class:`SingleEnv`, unless ``vector_env`` is set).

    ``reward_scale`` is applied here, once, to what is stored; the returns reported by
    :meth:`pop_episode_returns` are the env's own, unscaled.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], seed: int, env_id: str,
                 reward_scale: float = 1.0, vector_env: bool = False,
                 obs_shape: tuple[int, ...] | None = None):
        self.env_id = env_id
        self.obs_shape = None if obs_shape is None else tuple(obs_shape)
        self.num_envs = len(env_fns)
        if self.num_envs == 1 and not vector_env:
            self.envs = SingleEnv(env_fns[0])
        else:
            self.envs = gym.vector.SyncVectorEnv(
                list(env_fns), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.reward_scale = float(reward_scale)
        self.obs, _ = self.envs.reset(seed=[seed + i for i in range(self.num_envs)])
        self._ep_return = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, np.int64)
        self._finished: list[float] = []
        self.env_steps = 0
        self._check_obs(self.obs, 0)

    def collect(self, steps_per_env: int, policy: Callable[[np.ndarray], np.ndarray],
                with_done: bool = False):
        """Step every env ``steps_per_env`` times with ``policy(obs) -> actions``. The arrays
        are step-major (row t * num_envs + i is env i's step t); ``with_done`` adds ``done``
        (terminated or truncated: the episode ended there), which on-policy learners need."""
        fields = ("obs", "action", "reward", "next_obs", "terminated") + (("done",) if with_done else ())
        out = {k: [] for k in fields}
        for _ in range(steps_per_env):
            action = np.asarray(policy(self.obs), dtype=np.float32)
            if not np.all(np.isfinite(action)):
                raise NonFiniteActionError(f"a non-finite action at env step {self.env_steps}")
            next_obs, reward, terminated, truncated, info = self.envs.step(action)
            self.env_steps += self.num_envs
            reward = np.asarray(reward, np.float64)
            if not np.all(np.isfinite(reward)):
                raise EnvError(f"env {self.env_id!r} returned a non-finite reward at env step"
                               f" {self.env_steps}")
            self._check_obs(next_obs, self.env_steps)
            done = np.logical_or(terminated, truncated)
            # With same-step autoreset, next_obs of a finished env is already the reset obs;
            # the true last observation is in info["final_obs"].
            stored_next = next_obs
            if done.any():
                stored_next = next_obs.copy()
                for i in np.flatnonzero(done):
                    stored_next[i] = info["final_obs"][i]
                check_finite_obs(stored_next, self.env_id, self.env_steps)
            out["obs"].append(self.obs)
            out["action"].append(action)
            out["reward"].append((reward * self.reward_scale).astype(np.float32))
            out["next_obs"].append(stored_next)
            out["terminated"].append(np.asarray(terminated, np.float32))
            if with_done:
                out["done"].append(done.astype(np.float32))
            self._ep_return += reward
            self._ep_len += 1
            for i in np.flatnonzero(done):
                self._finished.append(float(self._ep_return[i]))
                self._ep_return[i] = 0.0
                self._ep_len[i] = 0
            self.obs = next_obs
        return {k: np.concatenate(v, axis=0) for k, v in out.items()}

    def restart(self, seed: int) -> None:
        """End the current episodes and reset every env from ``seed + i`` (checkpoints do
        this, so a resumed run sees the same env states as one that ran straight through)."""
        self.obs, _ = self.envs.reset(seed=[seed + i for i in range(self.num_envs)])
        self._ep_return[:] = 0.0
        self._ep_len[:] = 0
        self._check_obs(self.obs, self.env_steps)

    def _check_obs(self, obs, step: int) -> None:
        """Finite, and of the shape the observation space declares (else a clear EnvError
        instead of a numpy error deep inside the buffer)."""
        if self.obs_shape is not None and np.shape(obs)[1:] != self.obs_shape:
            raise EnvError(f"env {self.env_id!r} returned an observation of shape"
                           f" {np.shape(obs)[1:]} at env step {step}; its observation space"
                           f" declares {self.obs_shape}")
        check_finite_obs(obs, self.env_id, step)

    @property
    def env(self):
        """The gymnasium env stepped (one env), or the vector env of several."""
        return self.envs.env if isinstance(self.envs, SingleEnv) else self.envs

    def close(self) -> None:
        self.envs.close()
