"""Evaluation of a policy: K episodes run side by side, one batched action call per step."""

from __future__ import annotations

from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from .envs import check_finite_obs


class Evaluator:
    """Plays ``episodes`` evaluation episodes on the envs made by ``env_fns``, side by side
    (one episode per env and round; with fewer envs than episodes, in several rounds).

    Episode k always starts from ``reset(seed=seed + k)``, so successive evaluations compare
    the policy on the same start states and two runs with one seed evaluate identically.
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], episodes: int, seed: int,
                 env_id: str):
        self.envs = [fn() for fn in env_fns[:episodes]]
        self.episodes = int(episodes)
        self.seed = int(seed)
        self.env_id = env_id

    def run(self, act: Callable[[np.ndarray], np.ndarray], max_steps: int | None = None,
            on_frame: Callable[[int], None] | None = None) -> np.ndarray:
        """Undiscounted, unscaled returns, shape (episodes,). ``act`` maps an
        (n_envs, obs_dim) array to actions; finished envs are not stepped."""
        out = []
        for first in range(0, self.episodes, len(self.envs)):
            envs = self.envs[: min(len(self.envs), self.episodes - first)]
            out.append(self._round(envs, first, act, max_steps, on_frame))
        return np.concatenate(out)

    def _round(self, envs, first_episode, act, max_steps, on_frame):
        n = len(envs)
        first = [env.reset(seed=self.seed + first_episode + k)[0] for k, env in enumerate(envs)]
        obs = np.stack(first).astype(np.float32)
        returns = np.zeros(n)
        active = np.ones(n, bool)
        t = 0
        while active.any() and (max_steps is None or t < max_steps):
            actions = np.asarray(act(obs))
            for k in np.flatnonzero(active):
                o, r, term, trunc, _ = envs[k].step(actions[k])
                returns[k] += float(r)
                obs[k] = o
                if term or trunc:
                    active[k] = False
            if on_frame is not None:
                on_frame(t)
            t += 1
            check_finite_obs(obs, self.env_id, t)
        return returns

    def close(self) -> None:
        for env in self.envs:
            env.close()
