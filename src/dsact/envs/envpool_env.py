"""EnvPool's C++ environments behind gymnasium's single-env interface (``--env-backend envpool``).

EnvPool (``pip install 'dsact[envpool]'``) steps CarRacing 6.6x faster than gymnasium's Python
implementation; one EnvPool MuJoCo env is slower than gymnasium's (0.26-0.53x: EnvPool's speed
comes from many envs on its C++ threads, which one env at a time does not use). Figures: README,
``benchmarks/env_backends.py``.
:class:`EnvPoolEnv` is one EnvPool env as a ``gymnasium.Env``, so the samplers, the evaluator
and the bias estimator take it unchanged:

* the same spaces as the gymnasium task of that id (CarRacing with the paper's 2 actions);
* ``reset(seed=s)`` starts a fresh EnvPool env seeded with ``s`` (EnvPool seeds at
  construction; construction is cheap), ``reset()`` continues the env's own random stream;
* ``terminated`` / ``truncated`` as EnvPool reports them: the time limit is a truncation,
  a true terminal state a termination, as in gymnasium (tested per task).

EnvPool's episodes are not gymnasium's episodes for the same seed (different random number
generators), and some tasks differ in detail (where: README, section EnvPool).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np

from . import EnvError
from .tasks import car_racing_actions

#: dsact env id -> (EnvPool task id, EnvPool constructor settings, 2-action CarRacing mapping)
ENVPOOL_IDS: dict[str, tuple[str, dict, bool]] = {
    "dsact/CarRacing-2action-v3": ("CarRacing-v3", {}, True),
    "dsact/Ant-v4-contact": ("Ant-v4", {"use_contact_force": True}, False),
}


def envpool_task(env_id: str) -> tuple[str, dict, bool]:
    """EnvPool's id and settings for ``env_id``; raises :class:`EnvError` when EnvPool is
    not installed or has no such task."""
    try:
        import envpool
    except ImportError:
        raise EnvError("--env-backend envpool needs EnvPool: pip install 'dsact[envpool]'") from None
    task = ENVPOOL_IDS.get(env_id, (env_id, {}, False))
    if task[0] not in envpool.list_all_envs():
        raise EnvError(f"EnvPool has no task {task[0]!r} (for env {env_id!r}); use"
                       " --env-backend gymnasium, or an id EnvPool lists"
                       " (envpool.list_all_envs())")
    return task


_SPACES: dict[str, tuple[gym.Space, gym.Space]] = {}


def _gymnasium_spaces(env_id: str, pool, two_actions: bool):
    """The gymnasium task's spaces, after checking that EnvPool's have the same shapes and
    dtypes (EnvPool declares some bounds differently, e.g. BipedalWalker's observation
    bounds; its action spaces are float64 where gymnasium's are float32)."""
    if env_id not in _SPACES:
        from . import make_env
        probe = make_env(env_id)
        obs_space, act_space = probe.observation_space, probe.action_space
        probe.close()
        with warnings.catch_warnings():  # EnvPool's float64 bounds; gymnasium's are kept
            warnings.filterwarnings("ignore", message=".*precision lowered.*")
            pool_obs, pool_act = pool.observation_space, pool.action_space
        if pool_obs.shape != obs_space.shape or pool_obs.dtype != obs_space.dtype:
            raise EnvError(f"EnvPool's {env_id!r} observes {pool_obs.shape} {pool_obs.dtype};"
                           f" gymnasium's {obs_space.shape} {obs_space.dtype}: use"
                           " --env-backend gymnasium")
        if not two_actions and pool_act.shape != act_space.shape:  # (CarRacing: 3 -> 2)
            raise EnvError(f"EnvPool's {env_id!r} has actions of shape {pool_act.shape};"
                           f" gymnasium's {act_space.shape}: use --env-backend gymnasium")
        _SPACES[env_id] = (obs_space, act_space)
    return _SPACES[env_id]


class EnvPoolEnv(gym.Env):
    """One EnvPool env with gymnasium's ``reset``/``step`` (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, env_id: str):
        self._task, self._kwargs, self._two_actions = envpool_task(env_id)  # EnvPool installed?
        import envpool

        self._envpool = envpool
        self._pool = self._make(0)
        self.observation_space, self.action_space = _gymnasium_spaces(env_id, self._pool,
                                                                      self._two_actions)
        limit = int(self._pool.spec.config.max_episode_steps)
        self.spec = gym.envs.registration.EnvSpec(
            id=env_id, entry_point="dsact.envs.envpool_env:EnvPoolEnv",
            max_episode_steps=limit, kwargs={"env_id": env_id})

    def _make(self, seed: int):
        return self._envpool.make_gymnasium(self._task, num_envs=1, seed=int(seed) % 2**31,
                                            **self._kwargs)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._pool.close()
            self._pool = self._make(seed)
        obs, _ = self._pool.reset()
        return obs[0], {}

    def step(self, action):
        a = car_racing_actions(action) if self._two_actions else np.asarray(action, np.float32)
        obs, reward, terminated, truncated, _ = self._pool.step(a[None])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), {}

    def close(self):
        self._pool.close()
