"""The classical controller of the robot task: the anchor every learned policy is measured
against, and the base command of the residual task (``dsact/MobileRobot-v8``; imports no JAX).

Pure pursuit (a lookahead point on the path, steered to by the curvature 2 sin(alpha) / L_d)
with proportional loops on speed and turn rate, and one reactive rule: when an obstacle's
predicted closest approach within ``horizon`` seconds comes nearer than the two radii plus
``margin``, the lookahead point moves ``avoid_offset`` metres to the side away from the
obstacle. It reads the env's true state and path (a learned policy sees only its observation),
so it is a fair but not a weak anchor.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import wrap


class PurePursuit:
    """``controller(obs, env) -> action`` (acceleration, angular acceleration)."""

    def __init__(self, lookahead: float = 0.6, k_v: float = 3.0, k_w: float = 6.0,
                 avoid_offset: float = 0.9, horizon: float = 5.0, margin: float = 0.3):
        self.lookahead, self.k_v, self.k_w = lookahead, k_v, k_w
        self.avoid_offset, self.horizon, self.margin = avoid_offset, horizon, margin

    def reset(self) -> None:
        """Forget the latched side (a new drive)."""
        self._latched = None

    def side_to_avoid(self, env) -> tuple[float, float]:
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

    def __call__(self, obs, env) -> np.ndarray:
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


class ResidualController:
    """A residual policy as the robot runs it (``controller(obs, env) -> command``): each
    cycle the classical controller's command for the robot's state, the observation with that
    command appended in bound units (as ``MobileRobotEnv(residual=...)`` builds it), the
    policy's correction clipped to ``residual`` of each bound, and their sum clipped to the
    bounds. Driving the plain env (``residual`` 0) with it is, step for step, the residual
    env driven by the policy (exactly when the command reaches the env as float64; to float32
    rounding through a drive that passes it on as float32): the classical controller runs
    inside the same control cycle as the policy, where its cost counts (``dsact deploy
    bench``, ``dsact deploy run``). ``act(obs) -> correction``: the numpy runtime, an ONNX
    session's call or a dsact Policy."""

    def __init__(self, act, residual: float, params):
        p = params  # the robot's RobotParams: the command's bounds
        self.act, self.classical = act, PurePursuit()
        self.scale = np.array([p.a_max, p.alpha_max])
        self.bound = float(residual) * self.scale

    def reset(self) -> None:
        self.classical.reset()

    def __call__(self, obs, env) -> np.ndarray:
        base = np.asarray(self.classical(None, env), np.float64)
        seen = np.concatenate([np.asarray(obs, np.float32),
                               np.asarray(base / self.scale, np.float32)])
        correction = np.asarray(self.act(seen), np.float64).reshape(2)
        # float64 out, so the env applies exactly the sum the residual env forms
        return np.clip(base + np.clip(correction, -self.bound, self.bound),
                       -self.scale, self.scale)
