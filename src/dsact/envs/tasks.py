"""The paper's 12 tasks in one table (spec section 7), the discrete-action tasks beside them,
and the wrappers two of them need.

Each :class:`Task` names the gymnasium id dsact trains on (registered here when the paper's
setting needs constructor arguments or a wrapper), the observation shape and action size it
gives, the paper's sizes, the paper's published results (spec section 9) for the reports, and
the ``-v5`` id as a documented alternative where gymnasium 1.x has one.

The values a task sets on a run (Hopper's gamma 0.999, ...) are presets: they live with the
other presets in :mod:`dsact.config.presets`.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np


class PaperCarRacingActions(gym.ActionWrapper):
    """CarRacing with the paper's 2 actions: [steer, gas-brake] in [-1, 1]^2.

    steer passes through; a positive second action is gas (in [0, 1]), a negative one brake
    (its magnitude, in [0, 1]); gas and brake are never applied together."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def action(self, action):
        return car_racing_actions(action)


def car_racing_actions(action) -> np.ndarray:
    """[steer, gas-brake] in [-1, 1]^2 -> CarRacing's [steer, gas, brake]: steer passes
    through, gas = max(gb, 0), brake = max(-gb, 0) (clipped to the box first)."""
    a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
    steer, gb = float(a[0]), float(a[1])
    return np.array([steer, max(gb, 0.0), max(-gb, 0.0)], np.float32)


class ScaleReward(gym.RewardWrapper):
    """Multiply the reward by ``scale``, once; the unscaled reward is in
    ``info["unscaled_reward"]`` so that logged returns stay the env's own.

    For your own loops. dsact's trainers do not wrap their envs with it: the sampler applies
    ``reward_scale`` to what it stores (the same multiplication, once) and logs the env's own
    returns, so a run's env is never scaled twice."""

    def __init__(self, env: gym.Env, scale: float):
        super().__init__(env)
        self.scale = float(scale)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["unscaled_reward"] = reward
        return obs, self.scale * reward, terminated, truncated, info

    def reward(self, reward):  # the RewardWrapper interface
        return self.scale * reward


class SlowSteps(gym.Wrapper):
    """Each step lasts at least ``seconds`` of wall time, spent sleeping (no CPU): a stand-in
    for a slow simulator or a robot's control period, so that sampling at scale can be shown
    on a machine with few cores (benchmarks/ray_async_scaling.py). ``dsact/SlowPendulum-v1``
    is Pendulum-v1 at 10 ms per step."""

    def __init__(self, env: gym.Env, seconds: float):
        super().__init__(env)
        self.seconds = float(seconds)

    def step(self, action):
        import time
        t0 = time.perf_counter()
        out = self.env.step(action)
        time.sleep(max(self.seconds - (time.perf_counter() - t0), 0.0))
        return out


def _make_slow_pendulum(step_seconds: float = 0.01, **kwargs):
    return SlowSteps(gym.make("Pendulum-v1", **kwargs), step_seconds)


def _make_car_racing(**kwargs):
    return PaperCarRacingActions(gym.make("CarRacing-v3", **kwargs))


def _make_ant_contact(**kwargs):
    return gym.make("Ant-v4", use_contact_forces=True, **kwargs)


#: MinAtar's games (Young and Tian 2019, the ``minatar`` package): 10 x 10 grids of C boolean
#: channels, the minimal action set, sticky actions (0.1) as the package has them. Name ->
#: (the package's game, channels C, actions in the minimal set).
MINATAR_GAMES = {"Asterix": ("asterix", 4, 5), "Breakout": ("breakout", 4, 3),
                 "Freeway": ("freeway", 7, 3), "Seaquest": ("seaquest", 10, 6),
                 "SpaceInvaders": ("space_invaders", 6, 4)}


def _make_minatar(game: str, **kwargs):
    """A MinAtar game with its 10 x 10 x C boolean grid as a uint8 image, 0 or 255 (a pixel
    image, which the conv encoder scales to [0, 1]; 100 C bytes a frame in the buffer)."""
    try:
        from minatar.gym import BaseEnv
    except ImportError:
        from ..envs import EnvError
        raise EnvError("the MinAtar tasks need the minatar package: pip install"
                       " 'dsact[minatar]'") from None
    env = BaseEnv(game, use_minimal_action_set=True, **kwargs)
    shape = tuple(env.observation_space.shape)
    env = gym.wrappers.TransformObservation(
        env, lambda obs: np.asarray(obs, np.uint8) * np.uint8(255),
        gym.spaces.Box(0, 255, shape, np.uint8))
    return gym.wrappers.TimeLimit(env, MINATAR_MAX_STEPS)


#: Frames after which a MinAtar episode is truncated (the games bound themselves except
#: Seaquest and Space Invaders, which a good policy can play on).
MINATAR_MAX_STEPS = 10_000


_REGISTERED = False


def register_tasks() -> None:
    """Register the ids that need arguments or wrappers (idempotent)."""
    global _REGISTERED
    if _REGISTERED:
        return
    if "dsact/Ant-v4-contact" not in gym.registry:
        gym.register("dsact/Ant-v4-contact", entry_point=_make_ant_contact)
    if "dsact/SlowPendulum-v1" not in gym.registry:
        gym.register("dsact/SlowPendulum-v1", entry_point=_make_slow_pendulum)
    if "dsact/CarRacing-2action-v3" not in gym.registry:
        gym.register("dsact/CarRacing-2action-v3", entry_point=_make_car_racing)
    for name, (game, _, _) in MINATAR_GAMES.items():
        if f"dsact/MinAtar-{name}-v1" not in gym.registry:
            gym.register(f"dsact/MinAtar-{name}-v1", entry_point=_make_minatar,
                         kwargs={"game": game})
    from .robot import register as register_robot
    register_robot()
    _REGISTERED = True


@dataclass(frozen=True)
class Task:
    name: str
    env_id: str
    obs_shape: tuple[int, ...]
    act_dim: int
    paper_obs: str                     # as the paper's Fig. f:envs states it
    alternative: str | None = None     # a newer gymnasium id (different obs size)
    paper_dsac_t: float | None = None  # the paper's benchmark table: DSAC-T average final return
    paper_sac: float | None = None     # the paper's benchmark table: SAC
    paper_dsac_t_std: float | None = None
    paper_bias: float | None = None    # the paper's bias table: DSAC-T
    note: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "env_id": self.env_id, "obs_shape": list(self.obs_shape),
                "act_dim": self.act_dim, "paper_obs": self.paper_obs,
                "alternative": self.alternative, "note": self.note}


#: The paper's tasks, in its order (its benchmark table). Results from spec section 9.
TASKS: dict[str, Task] = {t.name: t for t in [
    Task("Humanoid", "Humanoid-v4", (376,), 17, "376", "Humanoid-v5 (348 obs)",
         10829, 9335, 243, -42.29),
    Task("Ant", "dsact/Ant-v4-contact", (111,), 8, "111", "Ant-v5 (105 obs)",
         7086, 6427, 261, -10.55, note="Ant-v4 with use_contact_forces=True"),
    Task("HalfCheetah", "HalfCheetah-v4", (17,), 6, "17", "HalfCheetah-v5",
         17025, 16573, 157, 23.95),
    Task("Walker2d", "Walker2d-v4", (17,), 6, "17", "Walker2d-v5",
         6424, 6200, 147, -0.79),
    Task("InvertedDoublePendulum", "InvertedDoublePendulum-v4", (11,), 1, "6",
         "InvertedDoublePendulum-v5 (9 obs)", 9360, 9360, 0, 2.60,
         note="the paper states 6 observations; gymnasium's v4 has 11"),
    Task("Hopper", "Hopper-v4", (11,), 3, "11", "Hopper-v5",
         3688, 3551, 61, -7.00),
    Task("Pusher", "Pusher-v5", (23,), 7, "23", None, -19, -20, 1, -6.83,
         note="Pusher-v4 needs mujoco<3; v5 has the paper's 23 observations"),
    Task("Reacher", "Reacher-v4", (11,), 2, "11", "Reacher-v5 (10 obs)", -3, -3, 0, -5.46),
    Task("Swimmer", "Swimmer-v4", (8,), 2, "8", "Swimmer-v5", 138, 140, 6, 0.60),
    Task("BipedalWalker", "BipedalWalker-v3", (24,), 4, "24", None, 330, 327, 3, -3.80),
    Task("BipedalWalkerHardcore", "BipedalWalkerHardcore-v3", (24,), 4, "24", None,
         77, -14, 31, -30.36),
    Task("CarRacing", "dsact/CarRacing-2action-v3", (96, 96, 3), 2, "96x96x3", None,
         903, -12, 7, -117.07,
         note="[steer, gas-brake] mapped to gymnasium's 3 actions; pixels through the conv"
              " encoder; the official script's 200k buffer, 8 samples per iteration, 500k"
              " iterations"),
    Task("MobileRobot", "dsact/MobileRobot-v0", (13,), 2, "path and obstacle relative states",
         None, note="the paper's application, simulated (dsact/envs/robot.py); not in its tables"),
    # Discrete actions (not in the paper): gymnasium's classic tasks, act_dim the number of
    # actions; the solve thresholds are gymnasium's reward thresholds
    Task("CartPole", "CartPole-v1", (4,), 2, "4", None,
         note="2 discrete actions; solved at 475"),
    Task("Acrobot", "Acrobot-v1", (6,), 3, "6", None, note="3 discrete actions; solved at -100"),
    Task("LunarLander", "LunarLander-v3", (8,), 4, "8", None,
         note="4 discrete actions; solved at 200"),
    *(Task(f"MinAtar-{name}", f"dsact/MinAtar-{name}-v1", (10, 10, channels), actions,
           f"10x10x{channels} booleans as a uint8 image", None,
           note=f"MinAtar's {game} ({actions} discrete actions, the minimal set); needs"
                " pip install 'dsact[minatar]'")
      for name, (game, channels, actions) in MINATAR_GAMES.items()),
]}

#: The tasks with a Discrete action space (their ``act_dim``: the number of actions).
DISCRETE_TASKS = ("CartPole", "Acrobot", "LunarLander",
                  *(f"MinAtar-{name}" for name in MINATAR_GAMES))


def task_for_env(env_id: str) -> Task | None:
    """The task whose env id (or id name before ``-v``) matches ``env_id``, if any."""
    for t in TASKS.values():
        if t.env_id == env_id:
            return t
    return TASKS.get(str(env_id).split("/")[-1].split("-v")[0])


def resolve_task(name_or_id: str) -> Task:
    """A task by its name (``Hopper``) or env id (``Hopper-v4``)."""
    if name_or_id in TASKS:
        return TASKS[name_or_id]
    t = task_for_env(name_or_id)
    if t is None:
        from ..errors import ConfigError
        raise ConfigError(f"unknown task {name_or_id!r}; choose from {', '.join(TASKS)}")
    return t
