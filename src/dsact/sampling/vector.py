"""Samplers: own the training env(s) and the current observations; produce transitions.

The protocol every sampler follows (so EnvPool or Ray samplers can replace this one):
``collect(steps_per_env, policy) -> dict of arrays`` with fields obs, action, reward,
next_obs, terminated (leading axis steps_per_env * num_envs), plus ``env_steps`` and
``pop_episode_returns()`` for logging; ``episode_state()`` / ``load_episode_state()`` carry
the episodes under way across a checkpoint where a sampler can (:class:`VectorSampler`
replays them). The off-policy trainer's policies are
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


#: the longest episode (env steps) whose actions a sampler keeps to replay it after a resume
MAX_REPLAY_STEPS = 100_000


def _reset_record(env: gym.Env, seed) -> dict | None:
    """How a reset of ``env`` can be done again: its seed, or (a reset without one) the state
    of the env's random generator just before it; None when the env has no generator."""
    if seed is not None:
        return {"seed": int(seed)}
    rng = getattr(env.unwrapped, "_np_random", None)
    if not isinstance(rng, np.random.Generator):
        return None
    return {"rng": rng.bit_generator.state}


def _reset_as_recorded(env: gym.Env, record: dict):
    """Reset ``env`` as :func:`_reset_record` recorded; returns the observation."""
    if "seed" in record:
        return env.reset(seed=record["seed"])[0]
    state = record["rng"]
    bits = getattr(np.random, state["bit_generator"])()
    bits.state = state
    env.unwrapped._np_random = np.random.Generator(bits)
    return env.reset()[0]


class NotedResets(gym.Wrapper):
    """Notes how each reset of the env it wraps was done (:func:`_reset_record`) in
    ``record``, so that a vector env's autoresets can be replayed."""

    record: dict | None = None

    def reset(self, *, seed=None, options=None):
        self.record = _reset_record(self.env, seed)
        return self.env.reset(seed=seed, options=options)


class SingleEnv:
    """One env behind the slice of ``SyncVectorEnv``'s interface the sampler uses (batched
    reset/step, same-step autoreset with ``info["final_obs"]``), without its per-step
    bookkeeping: the paper's protocol steps one env, and at Humanoid the vector wrapper cost
    about 18% of the env's step time. Same seeds and resets, so the same transitions.
    ``records``: how the current episode's reset was done (:func:`_reset_record`)."""

    def __init__(self, env_fn: Callable[[], gym.Env]):
        self.env = env_fn()
        self._dtype = self.env.observation_space.dtype
        self.records: list[dict | None] = [None]

    def _batch(self, obs):
        return np.asarray(obs, dtype=self._dtype)[None]

    def reset(self, seed=None):
        seed = None if seed is None else seed[0]
        self.records = [_reset_record(self.env, seed)]
        obs, info = self.env.reset(seed=seed)
        return self._batch(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action[0])
        info = {}
        if terminated or truncated:
            info = {"final_obs": self._batch(obs)}
            self.records = [_reset_record(self.env, None)]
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

    def episode_state(self) -> tuple[dict[str, np.ndarray], dict] | None:
        """The episodes under way, as ``(arrays, meta)`` that :meth:`load_episode_state`
        continues, or None where this sampler cannot carry them (then a checkpoint restarts
        them)."""
        return None

    def load_episode_state(self, arrays: dict[str, np.ndarray], meta: dict) -> str | None:
        """Continue the episodes :meth:`episode_state` saved; returns None when they continue
        exactly, else why not (the caller restarts them)."""
        return f"{type(self).__name__} cannot continue episodes under way"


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
                [lambda fn=fn: NotedResets(fn()) for fn in env_fns],
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.reward_scale = float(reward_scale)
        self._ep_return = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, np.int64)
        self._finished: list[float] = []
        self.env_steps = 0
        self._reset(seed)

    def _reset(self, seed: int) -> None:
        self.obs, _ = self.envs.reset(seed=[seed + i for i in range(self.num_envs)])
        self._begun = self._records()
        self._actions: list[list[np.ndarray] | None] = [[] for _ in range(self.num_envs)]
        self._check_obs(self.obs, self.env_steps)

    def _records(self) -> list[dict | None]:
        """How each env's current episode began (:func:`_reset_record`)."""
        if isinstance(self.envs, SingleEnv):
            return list(self.envs.records)
        return [e.record for e in self.envs.envs]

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
            for i, log in enumerate(self._actions):  # kept to replay the episode (a resume)
                if log is not None:
                    log.append(action[i])
                    if len(log) > MAX_REPLAY_STEPS:
                        self._actions[i] = None
            if done.any():
                records = self._records()
                for i in np.flatnonzero(done):
                    self._finished.append(float(self._ep_return[i]))
                    self._ep_return[i] = 0.0
                    self._ep_len[i] = 0
                    self._begun[i], self._actions[i] = records[i], []
            self.obs = next_obs
        return {k: np.concatenate(v, axis=0) for k, v in out.items()}

    def restart(self, seed: int) -> None:
        """End the current episodes and reset every env from ``seed + i`` (checkpoints do
        this, so a resumed run sees the same env states as one that ran straight through)."""
        self._ep_return[:] = 0.0
        self._ep_len[:] = 0
        self._reset(seed)

    def episode_state(self) -> tuple[dict[str, np.ndarray], dict] | None:
        """The episodes under way: how each began (a seed, or its env's random state before
        an autoreset), the actions since, the current observations and return counters.
        None where an env's episode cannot be replayed (no random generator to restore, or
        longer than :data:`MAX_REPLAY_STEPS`)."""
        if any(b is None for b in self._begun) or any(a is None for a in self._actions):
            return None
        arrays = {"episodes/obs": np.asarray(self.obs)}
        for i, log in enumerate(self._actions):
            arrays[f"episodes/actions_{i}"] = np.stack(log) if log else np.zeros(0, np.float32)
        meta = {"begun": self._begun, "returns": self._ep_return.tolist(),
                "lengths": self._ep_len.tolist()}
        return arrays, meta

    def load_episode_state(self, arrays: dict[str, np.ndarray], meta: dict) -> str | None:
        """Replay each env's episode under way (reset as it began, then its actions) and
        check that it arrives at the saved observation and return; on any difference the
        envs restart as after a scheduled checkpoint and the reason is returned."""
        if len(meta["begun"]) != self.num_envs:
            return f"it had {len(meta['begun'])} envs, this run {self.num_envs}"
        subs = [self.envs.env] if isinstance(self.envs, SingleEnv) else self.envs.envs
        dtype = np.asarray(self.obs).dtype
        for i, env in enumerate(subs):
            actions = arrays[f"episodes/actions_{i}"]
            try:
                obs, total = _reset_as_recorded(env, meta["begun"][i]), 0.0
                for a in actions:
                    obs, reward, terminated, truncated, _ = env.step(a)
                    total += float(reward)
                    if terminated or truncated:
                        return f"env {i}'s episode ended early when replayed"
            except Exception as exc:  # an env that cannot be reset or stepped this way
                return f"env {i} could not be replayed ({type(exc).__name__}: {exc})"
            same = np.array_equal(np.asarray(obs, dtype), arrays["episodes/obs"][i])
            if not same or total != meta["returns"][i]:
                return (f"env {i} replayed to another state (the env is not deterministic"
                        " given its seed and actions)")
        self.obs = np.array(arrays["episodes/obs"], dtype)
        self._ep_return = np.array(meta["returns"], np.float64)
        self._ep_len = np.array(meta["lengths"], np.int64)
        self._begun = list(meta["begun"])
        self._actions = [list(arrays[f"episodes/actions_{i}"]) for i in range(self.num_envs)]
        return None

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
