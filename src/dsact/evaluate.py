"""Evaluation of a policy: K episodes run side by side, one batched action call per step."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from .envs import check_finite_obs


#: Evaluation step limit for envs that have no time limit of their own (``--eval-max-steps``).
DEFAULT_MAX_STEPS = 1000


def make_evaluator(rc, env_fns) -> "Evaluator":
    """The evaluator of a run's settings (:class:`dsact.config.RunConfig`) on the envs of
    ``env_fns``: its episodes, seed and step limit (the trainer's and the Ray evaluator's
    actor build the same one, so they evaluate from the same start states)."""
    return Evaluator(env_fns, rc.eval_episodes, rc.seed + 1_000_003, rc.env_id,
                     max_steps=rc.eval_max_steps or None)


class Evaluator:
    """Plays ``episodes`` evaluation episodes on the envs made by ``env_fns``, side by side
    (one episode per env and round; with fewer envs than episodes, in several rounds).

    Start states are drawn afresh for each evaluation but reproducibly: evaluation ``index``
    (the trainer passes its iteration) resets episode k with the k-th seed of
    ``SeedSequence([seed, index])``, so two runs with one seed evaluate identically and a
    resumed run continues the same sequence. Fresh states, as the authors' evaluator and SB3's
    draw them, keep one unlucky set of start states from biasing a whole learning curve:
    measured on Pendulum-v1 (seed 1, 8,000 iterations), the final policy scored -197.6 on the
    one fixed set of 10 start states earlier versions reused, and -160.7 +- 10.8 on 100 random
    ones (benchmarks/eval_start_states.py, docs/pendulum_eval_states.md).
    """

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], episodes: int, seed: int,
                 env_id: str, max_steps: int | None = None):
        self.envs = [fn() for fn in env_fns[:episodes]]
        self.episodes = int(episodes)
        self.seed = int(seed)
        self.env_id = env_id
        # An env without a time limit would make an evaluation episode endless: cap every
        # episode at max_steps, by default the env's own limit, else DEFAULT_MAX_STEPS.
        spec = getattr(self.envs[0], "spec", None) if self.envs else None
        own = getattr(spec, "max_episode_steps", None)
        self.max_steps = int(max_steps or own or DEFAULT_MAX_STEPS)
        self.cut_episodes = 0  # episodes of the last run() that hit max_steps without ending

    def start_seeds(self, index: int) -> list[int]:
        """The reset seeds of evaluation ``index``'s episodes."""
        seq = np.random.SeedSequence([self.seed, int(index)])
        return [int(x) for x in seq.generate_state(self.episodes)]

    def run(self, act: Callable[[np.ndarray], np.ndarray], max_steps: int | None = None,
            on_frame: Callable[[int], None] | None = None, index: int = 0) -> np.ndarray:
        """Undiscounted, unscaled returns, shape (episodes,). ``act`` maps an
        (n_envs, obs_dim) array to actions; finished envs are not stepped. An episode ends at
        ``max_steps`` (default: the evaluator's) and is then counted in ``cut_episodes``."""
        max_steps = self.max_steps if max_steps is None else int(max_steps)
        self.cut_episodes = 0
        seeds, out = self.start_seeds(index), []
        for first in range(0, self.episodes, len(self.envs)):
            envs = self.envs[: min(len(self.envs), self.episodes - first)]
            out.append(self._round(envs, seeds[first:first + len(envs)], act, max_steps, on_frame))
        return np.concatenate(out)

    def _round(self, envs, seeds, act, max_steps, on_frame):
        n = len(envs)
        first = [env.reset(seed=s)[0] for s, env in zip(seeds, envs)]
        obs = np.stack(first).astype(np.float32)
        returns = np.zeros(n)
        active = np.ones(n, bool)
        t = 0
        while active.any() and t < max_steps:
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
        self.cut_episodes += int(active.sum())
        return returns

    def close(self) -> None:
        for env in self.envs:
            env.close()


# --- value-estimation bias (spec section 8, the paper's bias table) -----------------------------------

def soft_returns(rewards: np.ndarray, logps: np.ndarray, alpha: float, gamma: float) -> np.ndarray:
    """The true soft value of each visited (s_t, a_t) of one episode:
    sum_k gamma^k r_{t+k} + sum_{k>=1} gamma^k (-alpha log pi(a_{t+k}|s_{t+k})).
    The entropy bonus starts at k = 1 because Q(s_t, a_t) conditions on a_t."""
    n = len(rewards)
    out = np.zeros(n)
    acc = 0.0  # sum_{k>=0} gamma^k (r_{t+k} - alpha log pi_{t+k}), built backwards
    for t in reversed(range(n)):
        acc = rewards[t] - alpha * logps[t] + gamma * acc
        out[t] = acc + alpha * logps[t]  # remove the k = 0 entropy term
    return out


def value_bias(q_estimates, rewards, logps, alpha: float, gamma: float, first: int = 200) -> float:
    """The official (2020 DSAC) evaluator's bias: mean over episodes and over the first
    ``first`` states of each of Q_estimate(s_t, a_t) - true soft value. Each argument is a
    list with one 1-d array per episode."""
    diffs = []
    for q, r, lp in zip(q_estimates, rewards, logps):
        true = soft_returns(np.asarray(r, np.float64), np.asarray(lp, np.float64), alpha, gamma)
        diffs.append(np.asarray(q, np.float64)[:first] - true[:first])
    return float(np.mean(np.concatenate(diffs)))


#: The discounted weight of an episode's rest that the rollout estimator may leave out.
TAIL_TOLERANCE = 1e-3


def rollout_length(gamma: float, first: int, limit: int, tol: float = TAIL_TOLERANCE) -> int:
    """Steps to play so that the true values of the first ``first`` states leave out at most
    ``tol`` of discounted weight (gamma^(L - first) <= tol), and never fewer than ``limit``:
    with gamma 0.99 and the first 200 states 888 (so 1000-step episodes need nothing more),
    with Hopper's 0.999 7,105."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"the value bias needs a discount in [0, 1); got {gamma}")
    if gamma == 0.0:
        return int(limit)
    return max(int(limit), int(first) + math.ceil(math.log(tol) / math.log(gamma)))


class BiasEstimator:
    """Plays ``episodes`` stochastic episodes side by side with the behaviour policy and
    returns ``{"value_bias": ...}`` (:func:`value_bias`). Rewards are multiplied by the run's
    reward scale, the units the critics learn in.

    ``tail`` says what the true value of a state near the env's time limit is. The critic
    bootstraps through a truncation, so it learns the value of the episode going on; the
    return cut at the limit (``"truncated"``, the authors' estimator, at most ``max_steps``
    steps) leaves the rest out, up to gamma^(limit - t) of the value of state t (0.999^800 =
    0.45 for Hopper's first 200 states), and charges that to the critic as overestimation.
    ``"rollout"`` plays each episode on past the limit (only a termination ends it) until the
    rest weighs at most :data:`TAIL_TOLERANCE` (:func:`rollout_length`), and also returns the
    truncated estimate of the same episodes as ``value_bias_truncated``. The envs must go on
    stepping after they report a truncation (gymnasium's time limit does; EnvPool's automatic
    reset does not, see :func:`dsact.config.check_run`)."""

    def __init__(self, env_fns, episodes: int, seed: int, env_id: str, reward_scale: float,
                 gamma: float, max_steps: int = 1000, first: int = 200, tail: str = "rollout"):
        if tail not in ("rollout", "truncated"):
            raise ValueError(f"tail must be 'rollout' or 'truncated'; got {tail!r}")
        self.envs = [fn() for fn in env_fns[:episodes]]
        self.episodes, self.seed, self.env_id = int(episodes), int(seed), env_id
        self.scale, self.gamma = float(reward_scale), float(gamma)
        self.max_steps, self.first, self.tail = int(max_steps), int(first), tail
        self.steps = (rollout_length(self.gamma, self.first, self.max_steps) if tail == "rollout"
                      else self.max_steps)

    def run(self, probe: Callable, key, state) -> dict[str, float]:
        """``probe(state, obs_batch, key, counter) -> (action, logp, q, alpha)``."""
        qs, rs, lps, cuts, alpha = [], [], [], [], 0.0
        counter = 0
        for start in range(0, self.episodes, len(self.envs)):
            envs = self.envs[: min(len(self.envs), self.episodes - start)]
            n = len(envs)
            obs = np.stack([e.reset(seed=self.seed + start + k)[0] for k, e in enumerate(envs)])
            obs = obs.astype(np.float32)
            rec = [([], [], []) for _ in range(n)]
            cut = np.full(n, self.max_steps)  # where the truncated estimator's episode ends
            active = np.ones(n, bool)
            for t in range(self.steps):
                if not active.any():
                    break
                counter += 1
                act, logp, q, a = (np.asarray(x) for x in probe(state, obs, key, counter))
                alpha = float(a)
                for k in np.flatnonzero(active):
                    o, r, term, trunc, _ = envs[k].step(act[k])
                    rec[k][0].append(q[k])
                    rec[k][1].append(self.scale * float(r))
                    rec[k][2].append(logp[k])
                    obs[k] = o
                    if term or trunc:
                        cut[k] = min(cut[k], t + 1)
                    if term or (trunc and self.tail == "truncated"):
                        active[k] = False
                check_finite_obs(obs, self.env_id, t)
            for (q_k, r_k, lp_k), c in zip(rec, cut):
                qs.append(np.array(q_k))
                rs.append(np.array(r_k))
                lps.append(np.array(lp_k))
                cuts.append(int(c))
        out = {"value_bias": value_bias(qs, rs, lps, alpha, self.gamma, self.first)}
        if self.tail == "rollout":
            out["value_bias_truncated"] = value_bias(
                [q[:c] for q, c in zip(qs, cuts)], [r[:c] for r, c in zip(rs, cuts)],
                [lp[:c] for lp, c in zip(lps, cuts)], alpha, self.gamma, self.first)
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()
