"""Environment construction and the checks that keep bad envs out of a run.

dsact accepts gymnasium envs with a flat Box observation space or a (height, width, channels)
uint8 image one, and a *finite* Box action space. Everything else is refused before training starts, with a message that
names the env and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ..config import ENV_BACKENDS, ConfigError


class EnvError(ConfigError):
    """An environment dsact cannot train on, or one that produced bad data."""


@dataclass(frozen=True)
class EnvSpec:
    """What the algorithm needs to know about an env (saved with a model)."""
    env_id: str
    obs_shape: tuple[int, ...]
    obs_dtype: str
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.obs_shape))

    @property
    def act_dim(self) -> int:
        return len(self.act_low)

    def to_dict(self) -> dict:
        return {"env_id": self.env_id, "obs_shape": list(self.obs_shape), "obs_dtype": self.obs_dtype,
                "act_low": list(self.act_low), "act_high": list(self.act_high)}

    @classmethod
    def from_dict(cls, d: dict) -> "EnvSpec":
        return cls(str(d["env_id"]), tuple(int(x) for x in d["obs_shape"]), str(d["obs_dtype"]),
                   tuple(float(x) for x in d["act_low"]), tuple(float(x) for x in d["act_high"]))


def make_env(env_id: str, backend: str = "gymnasium", **kwargs) -> gym.Env:
    """``gym.make`` (or, with ``backend="envpool"``, EnvPool's C++ env of that id, see
    :mod:`dsact.envs.envpool_env`) with errors turned into one clear :class:`EnvError`."""
    from .tasks import register_tasks
    register_tasks()
    if backend == "envpool":
        if kwargs:
            raise EnvError(f"the envpool backend takes no env arguments; got {sorted(kwargs)}")
        from .envpool_env import EnvPoolEnv
        return EnvPoolEnv(env_id)
    if backend != "gymnasium":
        raise EnvError(f"unknown env backend {backend!r}; choose one of {', '.join(ENV_BACKENDS)}")
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise EnvError(f"cannot make env {env_id!r}: {exc}") from None
    except (ImportError, ModuleNotFoundError) as exc:
        raise EnvError(f"env {env_id!r} needs a missing package: {exc}") from None


def with_action_bounds(env: gym.Env, low, high) -> gym.Env:
    """``env`` with a finite action space ``Box(low, high)`` declared on top of its own
    (e.g. an unbounded one); actions are clipped to the box before they reach ``env``.
    ``low``/``high``: scalars or arrays of the action shape. (gymnasium's ``ClipAction``
    cannot do this: it declares the *inner* space's bounds, infinite here, and
    ``RescaleAction`` refuses infinite bounds.)"""
    shape = env.action_space.shape
    lo = np.broadcast_to(np.asarray(low, np.float32), shape).copy()
    hi = np.broadcast_to(np.asarray(high, np.float32), shape).copy()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise EnvError(f"with_action_bounds needs finite bounds with high > low; got {low}, {high}")
    box = gym.spaces.Box(lo, hi, shape, np.float32)
    return gym.wrappers.TransformAction(env, lambda a: np.clip(a, lo, hi), box)


def env_spec(env_id: str, observation_space, action_space) -> EnvSpec:
    """Validate the spaces and return the :class:`EnvSpec`; raises :class:`EnvError`."""
    if not isinstance(action_space, gym.spaces.Box):
        raise EnvError(
            f"env {env_id!r} has a {type(action_space).__name__} action space; dsact's algorithms"
            " need a continuous Box action space"
        )
    low, high = np.asarray(action_space.low, np.float64), np.asarray(action_space.high, np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise EnvError(
            f"env {env_id!r} has an unbounded action space (low={low.tolist()}, high={high.tolist()});"
            " dsact's policies act inside a finite box: declare the range the env should get"
            " with dsact.envs.with_action_bounds(env, low, high) and pass that env instance"
        )
    if low.ndim != 1:
        raise EnvError(f"env {env_id!r} has a {low.ndim}-d action space; dsact needs a flat vector")
    if np.any(high <= low):
        raise EnvError(f"env {env_id!r} has an action space with high <= low")
    if not isinstance(observation_space, gym.spaces.Box):
        raise EnvError(
            f"env {env_id!r} has a {type(observation_space).__name__} observation space; dsact"
            " supports Box observations (wrap Dict spaces with gymnasium.wrappers.FlattenObservation)"
        )
    dtype = np.dtype(observation_space.dtype)
    if not (np.issubdtype(dtype, np.floating) or dtype == np.uint8):
        raise EnvError(f"env {env_id!r} has {dtype} observations; dsact supports float and uint8")
    shape = tuple(observation_space.shape)
    if len(shape) == 3 and dtype != np.uint8:
        raise EnvError(
            f"env {env_id!r} has {dtype} images of shape {shape}; the conv encoder takes uint8"
            " pixels (0-255, height x width x channels): convert the observations to uint8")
    if len(shape) not in (1, 3):
        raise EnvError(
            f"env {env_id!r} has observations of shape {shape}; dsact takes flat vectors or"
            " (height, width, channels) uint8 images (wrap others with"
            " gymnasium.wrappers.FlattenObservation)"
        )
    return EnvSpec(env_id, tuple(observation_space.shape), dtype.name,
                   tuple(float(x) for x in low), tuple(float(x) for x in high))


def check_finite_obs(obs: np.ndarray, env_id: str, step: int) -> None:
    """Raise :class:`EnvError` naming the env and step if an observation is NaN/Inf."""
    if not np.all(np.isfinite(obs)):
        raise EnvError(f"env {env_id!r} returned a non-finite observation at env step {step}")
