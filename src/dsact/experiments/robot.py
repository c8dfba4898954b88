"""The robot application's evaluation: seeded scenarios, a classical controller as the anchor,
and the metrics of ``dsact robot eval``.

The classical controller is pure pursuit (a lookahead point on the path, steered to by the
curvature 2 sin(alpha) / L_d) with proportional loops on speed and turn rate, and one reactive
rule: when an obstacle's predicted closest approach within ``horizon`` seconds comes nearer
than the two radii plus ``margin``, the lookahead point moves ``avoid_offset`` metres to the
side away from the obstacle. It reads the env's true state and path (the learned policy sees
only its observation), so it is a fair but not a weak anchor.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..envs.robot import MobileRobotEnv, wrap

FREE_GAP = 1.0  # m: "free stretches" are the steps with every obstacle this far away or more


class PurePursuit:
    """``controller(obs, env) -> action`` (acceleration, angular acceleration)."""

    def __init__(self, lookahead: float = 0.6, k_v: float = 3.0, k_w: float = 6.0,
                 avoid_offset: float = 0.9, horizon: float = 5.0, margin: float = 0.3):
        self.lookahead, self.k_v, self.k_w = lookahead, k_v, k_w
        self.avoid_offset, self.horizon, self.margin = avoid_offset, horizon, margin

    def reset(self) -> None:
        """Forget the latched side (a new drive)."""
        self._latched = None

    def side_to_avoid(self, env: MobileRobotEnv) -> tuple[float, float]:
        """``(side, seconds to the closest approach)``; side +1 (pass on the left), -1 (on the
        right) or 0 (no threat). A threat is an obstacle
        whose predicted closest approach to a robot going on at v_ref along its heading comes
        within the radii plus ``margin`` in ``horizon`` s. The robot passes behind a crossing
        obstacle (on the side it comes from), or on the far side of one moving along the
        path; the choice is kept while the threat lasts, so the robot does not dither."""
        p = env.p
        x, y, th = env.state[:3]
        heading = np.array([math.cos(th), math.sin(th)])
        normal = np.array([-math.sin(th), math.cos(th)])
        worst, side, when = math.inf, 0.0, math.inf
        for o in env.obstacles:
            if not o.present(env.t):
                continue
            d0 = o.position(env.t) - np.array([x, y])
            dv = o.velocity - p.v_ref * heading
            t_star = float(np.clip(-d0 @ dv / max(dv @ dv, 1e-9), 0.0, self.horizon))
            dist = float(np.hypot(*(d0 + dv * t_star)))
            if dist < o.radius + p.robot_radius + self.margin and dist < worst:
                worst, when = dist, t_star
                lateral_speed = float(o.velocity @ normal)
                if abs(lateral_speed) > 0.05:  # crossing: pass behind it
                    side = -1.0 if lateral_speed > 0 else 1.0
                else:  # along the path: pass on the far side of where it is
                    side = -1.0 if float(d0 @ normal) > 0 else 1.0
        if side == 0.0:
            self._latched = None
            return 0.0, math.inf
        if getattr(self, "_latched", None) is None:
            self._latched = side
        return self._latched, when

    def __call__(self, obs, env: MobileRobotEnv) -> np.ndarray:
        p = env.p
        x, y, th, v, w = env.state
        s, _, _ = env.path.project((x, y))
        target, heading = env.path.point_at(s + self.lookahead)
        side, t_close = self.side_to_avoid(env)
        v_des = p.v_ref
        if side:
            target = target + side * self.avoid_offset * np.array([-math.sin(heading), math.cos(heading)])
            v_des = p.v_ref * float(np.clip((t_close - 1.0) / 2.0, 0.0, 1.0))  # yield when close
        alpha = float(wrap(math.atan2(target[1] - y, target[0] - x) - th))
        dist = max(float(np.hypot(target[0] - x, target[1] - y)), 1e-6)
        w_des = float(np.clip(max(v, 0.1) * 2 * math.sin(alpha) / dist, -p.w_max, p.w_max))
        a = float(np.clip(self.k_v * (v_des - v), -p.a_max, p.a_max))
        al = float(np.clip(self.k_w * (w_des - w), -p.alpha_max, p.alpha_max))
        return np.array([a, al], np.float32)


def run_scenario(controller: Callable, seed: int, **env_kwargs) -> dict:
    """One seeded drive; returns its outcome, errors and trace (times in s, lengths in m)."""
    env = MobileRobotEnv(**env_kwargs)
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    lat, speed_err, free_speed_err, actions = [], [], [], []
    done = False
    while not done:
        action = np.asarray(controller(obs, env), np.float32)
        actions.append(action)
        obs, _, term, trunc, info = env.step(action)
        lat.append(abs(info["lateral_error"]))
        err = abs(env.state[3] - env.p.v_ref)
        speed_err.append(err)
        if env.min_gap() >= FREE_GAP:
            free_speed_err.append(err)
        done = term or trunc
    return {"seed": seed, "success": bool(info["success"]), "collision": bool(info["collision"]),
            "left_corridor": bool(info["left_corridor"]), "timeout": bool(trunc and not term),
            "time_s": env.t, "mean_lateral_error": float(np.mean(lat)),
            "max_lateral_error": float(np.max(lat)),
            "mean_free_speed_error": float(np.mean(free_speed_err)) if free_speed_err else math.nan,
            "trace": np.asarray(env.trace), "actions": np.asarray(actions),
            "obstacles": env.obstacles, "path": env.path}


def evaluate(controller: Callable, scenarios: int, first_seed: int = 10_000, **env_kwargs) -> dict:
    """Success rate (no collision, path completed), collision rate, lateral errors, speed error
    on the free stretches and time to complete, over ``scenarios`` seeded drives."""
    runs = [run_scenario(controller, first_seed + k, **env_kwargs) for k in range(scenarios)]
    done = [r["time_s"] for r in runs if r["success"]]
    return {
        "scenarios": scenarios, "first_seed": first_seed,
        "success_rate": float(np.mean([r["success"] for r in runs])),
        "collision_rate": float(np.mean([r["collision"] for r in runs])),
        "left_corridor_rate": float(np.mean([r["left_corridor"] for r in runs])),
        "timeout_rate": float(np.mean([r["timeout"] for r in runs])),
        "mean_lateral_error_m": float(np.mean([r["mean_lateral_error"] for r in runs])),
        "max_lateral_error_m": float(np.max([r["max_lateral_error"] for r in runs])),
        "mean_free_speed_error_m_s": float(np.nanmean([r["mean_free_speed_error"] for r in runs])),
        "mean_time_to_complete_s": float(np.mean(done)) if done else math.nan,
    }


def policy_controller(act: Callable) -> Callable:
    """A controller from a policy ``act(obs) -> action`` (a dsact Policy or NumpyPolicy)."""
    return lambda obs, env: act(obs)
