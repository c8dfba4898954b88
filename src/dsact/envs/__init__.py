"""Environment construction and the checks that keep bad envs out of a run.

dsact accepts gymnasium envs with a flat Box observation space or a (height, width, channels)
uint8 image one, and a *finite* Box action space or a Discrete one (the DSAC family and SAC
act on it through a categorical policy, :mod:`dsact.algos.discrete`). Everything else is refused
before training starts, with a message that names the env and the problem.
"""

from __future__ import annotations

import contextlib

import warnings
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ..errors import ConfigError

#: Who can simulate an env (``--env-backend``): gymnasium's envs, or EnvPool's C++ ones
#: (:mod:`dsact.envs.envpool_env`).
ENV_BACKENDS = ("gymnasium", "envpool")


class EnvError(ConfigError):
    """An environment dsact cannot train on, or one that produced bad data."""


@dataclass(frozen=True)
class EnvSpec:
    """What the algorithm needs to know about an env (saved with a model). ``wrappers``:
    for a run on an env *instance*, the wrappers it had beyond what ``gym.make(env_id)``
    builds (:func:`instance_wrappers`), which ``dsact eval`` cannot rebuild from the id.
    ``n_actions``: the number of actions of a Discrete action space (0: a continuous box).
    Everything downstream sees a Discrete space as a box of one action index, ``act_low``
    (0,) and ``act_high`` (n_actions - 1,), stored in the replay buffer as one float."""
    env_id: str
    obs_shape: tuple[int, ...]
    obs_dtype: str
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]
    wrappers: tuple[str, ...] = ()
    n_actions: int = 0

    @property
    def discrete(self) -> bool:
        return self.n_actions > 0

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.obs_shape))

    @property
    def act_dim(self) -> int:
        return len(self.act_low)

    def to_dict(self) -> dict:
        return {"env_id": self.env_id, "obs_shape": list(self.obs_shape), "obs_dtype": self.obs_dtype,
                "act_low": list(self.act_low), "act_high": list(self.act_high),
                **({"wrappers": list(self.wrappers)} if self.wrappers else {}),
                **({"n_actions": self.n_actions} if self.n_actions else {})}

    @classmethod
    def from_dict(cls, d: dict) -> "EnvSpec":
        return cls(str(d["env_id"]), tuple(int(x) for x in d["obs_shape"]), str(d["obs_dtype"]),
                   tuple(float(x) for x in d["act_low"]), tuple(float(x) for x in d["act_high"]),
                   tuple(str(w) for w in d.get("wrappers", ())), int(d.get("n_actions", 0)))


class IndexAction(gym.ActionWrapper):
    """A Discrete(n, start) env stepped with an action index in any of the forms dsact's
    pipeline holds it: a Python or numpy integer, or a float array of one element (a
    replay row, a policy's (1,) output). The action space stays the env's own Discrete."""

    def __init__(self, env: gym.Env):
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise EnvError(f"IndexAction takes a Discrete action space; got {env.action_space}")
        super().__init__(env)

    def action(self, action):
        index = int(np.rint(np.asarray(action, np.float64).reshape(-1)[0]))
        space = self.env.action_space
        if not 0 <= index < space.n:
            raise EnvError(f"action index {index} is outside this env's {space.n} actions")
        return int(space.start) + index


def index_actions(env: gym.Env) -> gym.Env:
    """``env`` wrapped in :class:`IndexAction` if its action space is Discrete (and it is not
    wrapped yet); any other env unchanged."""
    if isinstance(env.action_space, gym.spaces.Discrete) and not _chain(env, IndexAction):
        return IndexAction(env)
    return env


class ActionRepeat(gym.Wrapper):
    """Each action is held for ``repeat`` env frames; the step returns the last frame and the
    sum of the frames' rewards, and stops early where the episode ends. The episode's return
    is the env's own (the sum over all its frames); only the number of decisions shrinks."""

    def __init__(self, env: gym.Env, repeat: int):
        if int(repeat) != repeat or repeat < 1:
            raise EnvError(f"action_repeat must be a positive integer; got {repeat}")
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action):
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


class EndWithoutReward(gym.Wrapper):
    """Ends an episode (as a termination) after ``frames`` env frames in a row without a
    positive reward, as the authors' CarRacing wrapper does (GOPS: the mean of the last 100
    frame rewards <= -0.1, i.e. 100 frames at -0.1 without a tile); ``info`` then has
    ``ended_without_reward``. Standing still then costs a short episode, not 1,000 frames."""

    def __init__(self, env: gym.Env, frames: int):
        if int(frames) != frames or frames < 1:
            raise EnvError(f"end_without_reward must be a positive number of frames; got {frames}")
        super().__init__(env)
        self.frames = int(frames)
        self._since = 0

    def reset(self, **kwargs):
        self._since = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._since = 0 if reward > 0 else self._since + 1
        if self._since >= self.frames and not (terminated or truncated):
            terminated, info = True, {**info, "ended_without_reward": True}
        return obs, reward, terminated, truncated, info


class StackFrames(gym.Wrapper):
    """(H, W, C) uint8 images -> the last ``frames`` of them on the channel axis, oldest
    first, (H, W, frames * C); with ``grayscale``, each as one luminance channel
    (0.299 R + 0.587 G + 0.114 B) first. After a reset the first image fills the stack."""

    def __init__(self, env: gym.Env, frames: int, grayscale: bool = False):
        space = env.observation_space
        if not (isinstance(space, gym.spaces.Box) and len(space.shape) == 3
                and space.dtype == np.uint8):
            raise EnvError("frame_stack and grayscale take (height, width, channels) uint8"
                           f" images; this env's observations are {space}")
        if int(frames) != frames or frames < 1:
            raise EnvError(f"frame_stack must be a positive integer; got {frames}")
        if grayscale and space.shape[2] != 3:
            raise EnvError(f"grayscale takes RGB images (3 channels); got {space.shape[2]}")
        super().__init__(env)
        self.frames, self.grayscale = int(frames), bool(grayscale)
        h, w, c = space.shape
        self.observation_space = gym.spaces.Box(0, 255, (h, w, self.frames * (1 if grayscale else c)),
                                                np.uint8)
        self._stack: list[np.ndarray] = []

    def _image(self, obs) -> np.ndarray:
        obs = np.asarray(obs)
        if self.grayscale:
            obs = np.rint(obs.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32))
            obs = obs.astype(np.uint8)[..., None]
        return obs

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._stack = [self._image(obs)] * self.frames
        return np.concatenate(self._stack, axis=-1), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._stack = self._stack[1:] + [self._image(obs)]
        return np.concatenate(self._stack, axis=-1), reward, terminated, truncated, info


#: Wrappers ``gym.make`` adds by itself (not the user's).
_MAKE_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def instance_wrappers(env: gym.Env) -> tuple[str, ...]:
    """The wrappers of an env instance beyond what ``gym.make`` of its id adds, innermost
    first (gymnasium records them in ``env.spec.additional_wrappers``; an env without a spec
    lists every wrapper class it has)."""
    if env.spec is not None:
        return tuple(w.name for w in env.spec.additional_wrappers)
    names, e = [], env
    while isinstance(e, gym.Wrapper):
        names.append(type(e).__name__)
        e = e.env
    return tuple(n for n in reversed(names) if n not in _MAKE_WRAPPERS)


def _chain(env: gym.Env, kind: type) -> list:
    out, e = [], env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, kind):
            out.append(e)
        e = e.env
    return out


def evaluation_copy(env: gym.Env) -> gym.Env:
    """A copy of a training env instance to evaluate on: ``gym.make(env.spec)`` (its recorded
    wrappers rebuilt), with every :class:`gymnasium.wrappers.NormalizeObservation` reading the
    training env's running statistics, frozen: evaluation neither updates them nor starts from
    statistics of its own, so the policy sees observations scaled as in training. Envs whose
    copy would differ from what was trained on are refused with a :class:`ConfigError`."""
    from gymnasium.wrappers import NormalizeObservation, NormalizeReward

    if env.spec is None:
        raise ConfigError("this env instance has no gymnasium spec to copy for evaluation;"
                          " pass eval_env=... as well")
    if _chain(env, NormalizeReward):
        raise ConfigError("NormalizeReward changes the rewards an evaluation would report, and"
                          " its statistics would not carry over to the evaluation envs; drop it"
                          " (dsact's reward_scale= scales the training rewards only) or pass"
                          " eval_env=... as well")
    try:
        copy = gym.make(env.spec)
    except (gym.error.Error, ValueError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"cannot copy this env instance for evaluation ({reason}); pass"
                          " eval_env=... as well") from None
    ours, theirs = _chain(env, NormalizeObservation), _chain(copy, NormalizeObservation)
    if len(ours) != len(theirs):
        copy.close()
        raise ConfigError("the evaluation copy of this env instance has other observation"
                          " normalisers than the env itself; pass eval_env=... as well")
    for train, ev in zip(ours, theirs):
        ev.obs_rms = train.obs_rms  # shared, and updated by the training env only
        ev.update_running_mean = False
    return copy


@contextlib.contextmanager
def frozen_statistics(env: gym.Env | None):
    """While the block runs, the running statistics of ``env``'s wrappers
    (``NormalizeObservation``, ``NormalizeReward``) stay as they are: they scale what ``env``
    returns but learn nothing from it (their own switches, put back afterwards)."""
    from gymnasium.wrappers import NormalizeObservation, NormalizeReward

    wrappers = [] if env is None else (_chain(env, NormalizeObservation)
                                       + _chain(env, NormalizeReward))
    before = [w.update_running_mean for w in wrappers]
    for w in wrappers:
        w.update_running_mean = False
    try:
        yield
    finally:
        for w, was in zip(wrappers, before):
            w.update_running_mean = was


def make_run_env(rc, **kwargs) -> gym.Env:
    """The env a run's settings (:class:`dsact.config.RunConfig`) describe: its id, backend,
    early end, action repeat and frame stack (``kwargs``: env arguments, e.g. render_mode).
    Training, evaluation, the bias estimate, Ray actors and ``dsact eval`` all use it."""
    return make_env(rc.env_id, rc.env_backend, action_repeat=rc.action_repeat,
                    end_without_reward=rc.end_without_reward, frame_stack=rc.frame_stack,
                    grayscale=rc.grayscale, **kwargs)


def make_env(env_id: str, backend: str = "gymnasium", action_repeat: int = 1,
             end_without_reward: int = 0, frame_stack: int = 1, grayscale: bool = False,
             **kwargs) -> gym.Env:
    """``gym.make`` (or, with ``backend="envpool"``, EnvPool's C++ env of that id, see
    :mod:`dsact.envs.envpool_env`) with errors turned into one clear :class:`EnvError`; then,
    innermost first, :class:`IndexAction` on a Discrete action space, then
    :class:`EndWithoutReward` (counted in frames), :class:`ActionRepeat` and
    :class:`StackFrames` where their settings ask for them."""
    env = index_actions(_make_env(env_id, backend, **kwargs))
    if end_without_reward:
        env = EndWithoutReward(env, end_without_reward)
    if action_repeat != 1:
        env = ActionRepeat(env, action_repeat)
    if frame_stack != 1 or grayscale:
        env = StackFrames(env, frame_stack, grayscale)
    return env


def _make_env(env_id: str, backend: str, **kwargs) -> gym.Env:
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
        with warnings.catch_warnings():
            if env_id.startswith("dsact/"):  # our versions are variants side by side, none old
                warnings.filterwarnings("ignore", message=".*is out of date",
                                        category=DeprecationWarning)
            return gym.make(env_id, **kwargs)
    except gym.error.Error as exc:
        raise EnvError(f"cannot make env {env_id!r}: {exc}") from None
    except (ImportError, ModuleNotFoundError) as exc:
        module = env_id.split(":", 1)[0] if ":" in env_id else None
        if module is not None and f"No module named '{module.split('.')[0]}'" in str(exc):
            raise EnvError(f"cannot import {module!r} for env {env_id!r}: the module that"
                           " registers the env must be importable: install it, or put its folder"
                           f" on PYTHONPATH (e.g. PYTHONPATH=. dsact train --env {env_id})") from None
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
    n_actions = 0
    if isinstance(action_space, gym.spaces.Discrete):
        n_actions = int(action_space.n)
        if n_actions < 2:
            raise EnvError(f"env {env_id!r} has a Discrete action space of {n_actions} action;"
                           " there is nothing to choose")
        action_space = gym.spaces.Box(0.0, n_actions - 1.0, (1,), np.float32)
    if not isinstance(action_space, gym.spaces.Box):
        raise EnvError(
            f"env {env_id!r} has a {type(action_space).__name__} action space; dsact's algorithms"
            " need a continuous Box action space or a Discrete one"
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
                   tuple(float(x) for x in low), tuple(float(x) for x in high),
                   n_actions=n_actions)


def check_finite_obs(obs: np.ndarray, env_id: str, step: int) -> None:
    """Raise :class:`EnvError` naming the env and step if an observation is NaN/Inf."""
    if not np.all(np.isfinite(obs)):
        raise EnvError(f"env {env_id!r} returned a non-finite observation at env step {step}")
