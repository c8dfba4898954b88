"""The paper's application: a wheeled robot that tracks a reference path at 0.28 m/s and
avoids obstacles moving at a steady speed (``dsact/MobileRobot-v0``; imports no JAX).

Kinematic unicycle at 50 Hz: state (x, y, heading, v, w), actions = (linear acceleration,
angular acceleration), integrated by forward Euler on the clipped speeds. Every physical
constant is in :class:`RobotParams`; those the paper does not give are marked *assumed*.

Observation (float32, :data:`OBS_NAMES`): the robot relative to the path (lateral error,
heading error, heading error of the path 1 m ahead, progress as a fraction), its v and w, and
for the nearest obstacle(s) its position and velocity in the robot's frame, its heading
relative to the robot's, the gap between the two circles and a flag (0: no obstacle yet);
from v4 on, also the path's points 0.5, 1 and 2 m ahead in the robot's frame
(:data:`PREVIEW_OBS`), on a path drawn per episode (:data:`PATH_FAMILIES`). On the residual task
(``residual > 0``, v8) the action is a bounded correction of the classical controller's command,
which the observation ends with (:data:`RESIDUAL_OBS`); the reward's action terms are on the
command the drive receives.

Reward per step: -(w_lat e_lat^2 + w_head e_head^2 + w_speed (v cos e_head - v_ref)^2 + w_acc (a/a_max)^2
+ w_alpha (alpha/alpha_max)^2 + w_prox clip(1 - gap_pred/safe_gap, 0, 1)^2
+ (w_l1 + w_end ramp + w_clear clear) (sqrt(e_lat^2 + l1_width^2) - l1_width)
+ w_rate |a_t - a_{t-1}|^2 (in units of the bounds)), where gap_pred is the
smallest gap between the circles within ``horizon`` seconds if robot and obstacles kept their
velocities (the current gap when they move apart); a collision (circle overlap) or leaving the corridor around the
path ends the episode with ``-collision_penalty`` / ``-corridor_penalty``; reaching the end of
the path ends it with ``info["success"] = True``; the time limit truncates.

Geometry (:class:`PolylinePath`) and dynamics (:func:`unicycle_step`) are pure numpy functions,
tested on their own; rendering (:meth:`MobileRobotEnv.render`) draws with plain numpy.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import numpy as np

from .geometry import wrap


@dataclass(frozen=True)
class RobotParams:
    """Physical constants (SI units)."""

    dt: float = 0.02
    """control period, s (the paper: 50 Hz)"""
    v_ref: float = 0.28
    """desired speed, m/s (the paper)"""
    v_max: float = 0.8
    """speed limit, m/s (assumed; the paper's robot reached 0.5)"""
    v_min: float = 0.0
    """lowest speed, m/s (assumed: no reversing)"""
    w_max: float = 1.5
    """turn-rate limit, rad/s (assumed)"""
    a_max: float = 1.0
    """linear acceleration bound, m/s^2 (assumed)"""
    alpha_max: float = 3.0
    """angular acceleration bound, rad/s^2 (assumed)"""
    robot_radius: float = 0.35
    """footprint circle, m (assumed: a Geekplus M200 is about 0.7 m long)"""
    obstacle_radius: float = 0.3
    """obstacle circle, m (assumed)"""
    corridor: float = 1.5
    """an episode ends when the lateral error exceeds this, m (assumed)"""
    lookahead: float = 1.0
    """distance along the path of the second heading error, m"""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the per-step costs and the terminal penalties, each set by training runs
    (seed 1, paper protocol; the runs are described in docs/robot.md). A detour is cheap
    (lateral 0.3: 0.3 * 0.9^2 per step), crawling is dear (speed 20 on the speed *along the
    path*, v cos(heading error), so a loop costs more than standing still and a detour at an
    angle asks for more speed), and a collision or leaving the corridor (300) dearer than
    either: with penalties of 100 ending the episode was cheaper than a detour, and with 500
    and a smaller lateral weight the policy learned to crawl so that obstacles passed ahead of
    it. The proximity cost warns before contact: proximity * (1 - gap / safe_gap)^2 on the gap
    at the closest approach predicted within ``horizon`` s, so a collision course costs from
    the moment it is set and each small turn that widens the predicted miss pays at once (the
    action is an acceleration, three integrations from the lateral position, and white
    exploration noise alone rarely finds a detour). With these weights the checkpoint at
    200,000 iterations succeeded in 0.95 of 100 drives with no collision (the shipped policy)."""

    lateral: float = 0.3
    heading: float = 0.1
    speed: float = 20.0
    acc: float = 0.02
    alpha: float = 0.02
    collision_penalty: float = 300.0
    corridor_penalty: float = 300.0
    proximity: float = 2.0
    safe_gap: float = 0.5
    horizon: float = 3.0
    """seconds of the proximity cost's look-ahead (0: the current gap only)"""
    lateral_l1: float = 0.0
    """weight of a smoothed absolute lateral cost, sqrt(e^2 + l1_width^2) - l1_width: near the path it pulls back where the squared cost has gone flat (0.3 x 0.3^2 = 0.027 per step at 0.3 m, which the policy shipped for the v0 task never paid to remove: it rejoined within 0.1 m on 6% of drives); :data:`REJOIN_WEIGHTS`"""
    l1_width: float = 0.05
    """m; below it the absolute cost turns quadratic, so it has no kink on the path to chatter about"""
    end_lateral: float = 0.0
    """weight of the same smoothed absolute lateral cost over the last ``end_distance`` m of the path, ramping from 0 to full at its end: where the drive ends the robot must be back on the path (the v1 reward's cost along the whole path left its policy ending 0.3 m beside it); :data:`END_REJOIN_WEIGHTS`"""
    end_distance: float = 1.5
    """m of path before its end over which ``end_lateral`` ramps up (the last obstacle crossing is at 80% of the path, 1.2 m before the end of the 6 m one)"""

    lateral_clear: float = 0.0
    """weight of the smoothed absolute lateral cost while no obstacle is near, scaled by clear = min(1, predicted gap / clear_gap) (1 with none present): tracking pays in full where nothing needs avoiding and not at all at contact, so the detour stays cheap and the way back dear; :data:`TRACK_WEIGHTS`"""
    clear_gap: float = 1.5
    """m; the predicted gap at and beyond which ``lateral_clear`` applies in full"""
    closing_only: bool = False
    """the proximity cost and ``lateral_clear``'s gap count only obstacles closing in (the relative velocity points at the robot): one that has passed and moves away costs nothing and no longer excuses a lateral error, so the way back pays from the moment it is safe (v4's gap counted a receding obstacle until it was 0.5 m clear, charging the return while it lay beside the path); :data:`PASSING_WEIGHTS`"""
    lateral_excess: float = 0.0
    """weight of the lateral error beyond ``excess_start``, max(0, |e| - excess_start), per m and step: a cap on the detour's width that the squared and clearance costs leave cheap while an obstacle is near (v6's policy swerved 0.8-1.5 m wide where the classical controller passes at 0.75 m); :data:`NARROW_WEIGHTS`"""
    excess_start: float = 0.7
    """m; the lateral error from which ``lateral_excess`` charges (the classical controller's widest detour on the straight test set is 0.74 m)"""
    action_rate: float = 0.0
    """weight of the squared change of each action since the previous step, in units of its bound (((a_t - a_{t-1}) / a_max)^2 + the same for alpha): a cost on chatter itself, which the magnitude costs ``acc`` and ``alpha`` leave cheap when the mean action is small; the first step's previous action is zero (at rest); :data:`SMOOTH_WEIGHTS`"""

    speed_clear: bool = False
    """the speed term scaled by clear = min(1, predicted gap / clear_gap) as ``lateral_clear`` is (the gap of closing obstacles only with ``closing_only``): yielding to an obstacle that closes in costs nothing, so slowing down is never dearer than the collision it avoids (at 20 x 0.28^2 = 1.6 per step stood still, 3 s of yielding cost 235, near the collision's 300); :data:`YIELD_WEIGHTS`"""
    action_rate_l1: float = 0.0
    """weight of the smoothed absolute change of each action since the previous step, in units of its bound: sum_i sqrt((da_i / bound_i)^2 + rate_width^2) - rate_width, the form of the action-rate row (mean |a_t - a_{t-1}| / dt) that the ship rule compares, where ``action_rate``'s square leaves small, frequent changes almost free; the first step's previous action is zero (at rest); :data:`YIELD_WEIGHTS`"""
    rate_width: float = 0.002
    """bound units; below it ``action_rate_l1`` turns quadratic (a change of 0.002 of the bound per step is a rate of 0.1 m/s^3 for the acceleration, a tenth of the classical controller's)"""

    def __post_init__(self):
        if not self.rate_width > 0:
            raise ValueError(f"rate_width must be positive; got {self.rate_width}")
        if not self.end_distance > 0:
            raise ValueError(f"end_distance must be positive (m); got {self.end_distance}")
        if not self.excess_start >= 0:
            raise ValueError(f"excess_start must be >= 0 (m); got {self.excess_start}")
        if not self.clear_gap > 0:
            raise ValueError(f"clear_gap must be positive (m); got {self.clear_gap}")


@dataclass(frozen=True)
class Perturbation:
    """What the kinematic simulator leaves out of a real robot, each off by default: a policy
    is deployed only if it tolerates them (``dsact robot eval --perturb NAME=VALUE``; trained
    with draws from :data:`RANDOMIZATION` in ``dsact/MobileRobotRandomized-v0``)."""

    action_delay: int = 0
    """control steps between a command and its effect (the first ones apply zero)"""
    obs_noise: float = 0.0
    """standard deviation of Gaussian noise added to every observation entry"""
    accel_scale: float = 1.0
    """the plant's acceleration bounds as a multiple of a_max and alpha_max (commands beyond them are clipped)"""
    speed_gain: float = 1.0
    """share of the commanded accelerations that the drive delivers (wheel slip, speed-tracking error; the nominal bounds still hold)"""
    obstacle_speed_change: float = 0.0
    """each obstacle's velocity is multiplied, once, at a random moment of its crossing, by U(1 - x, 1 + x)"""

    def __post_init__(self):
        if not (isinstance(self.action_delay, int) and 0 <= self.action_delay <= 50):
            raise ValueError(f"action_delay must be an integer from 0 to 50 control steps; got"
                             f" {self.action_delay!r}")
        for name, lo, hi in (("obs_noise", 0.0, math.inf), ("accel_scale", 1e-3, 1.0),
                             ("speed_gain", 1e-3, 2.0), ("obstacle_speed_change", 0.0, 1.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and lo <= value <= hi):
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}]; got {value!r}")


#: The ranges of domain randomisation, drawn per episode from the env's seeded generator:
#: integers for the delay, uniform for the others.
RANDOMIZATION = {"action_delay": (0, 2), "obs_noise": (0.0, 0.02), "accel_scale": (0.7, 1.0),
                 "speed_gain": (0.8, 1.0), "obstacle_speed_change": (0.0, 0.5)}


def perturbation(value) -> Perturbation:
    """A :class:`Perturbation` from one, from a mapping of its fields, or none (nominal)."""
    if value is None or isinstance(value, Perturbation):
        return value or Perturbation()
    names = set(Perturbation.__dataclass_fields__)
    unknown = sorted(set(value) - names)
    if unknown:
        raise ValueError(f"unknown perturbation {', '.join(unknown)}; choose from"
                         f" {', '.join(sorted(names))}")
    return Perturbation(**value)


OBS_NAMES = ("lateral_error", "heading_error", "heading_error_ahead", "progress", "v", "w")
OBSTACLE_OBS = ("dx", "dy", "dvx", "dvy", "rel_heading", "gap", "present")
#: Per preview distance, after the obstacles: the path's point that far ahead of the robot's
#: projection on it, in the robot's frame (forward, left), m.
PREVIEW_OBS = ("ahead_x", "ahead_y")
#: Last, on the residual task: the classical controller's command for this state, in units of
#: each bound (a / a_max, alpha / alpha_max), which the action corrects.
RESIDUAL_OBS = ("base_accel", "base_angular_accel")


def unicycle_step(state: np.ndarray, action: np.ndarray, p: RobotParams) -> np.ndarray:
    """(x, y, heading, v, w) after one step of (acceleration, angular acceleration), both
    clipped to their bounds; speeds clipped to their limits before they move the robot."""
    x, y, th, v, w = state
    a = float(np.clip(action[0], -p.a_max, p.a_max))
    al = float(np.clip(action[1], -p.alpha_max, p.alpha_max))
    v = float(np.clip(v + a * p.dt, p.v_min, p.v_max))
    w = float(np.clip(w + al * p.dt, -p.w_max, p.w_max))
    return np.array([x + v * math.cos(th) * p.dt, y + v * math.sin(th) * p.dt,
                     float(wrap(th + w * p.dt)), v, w])


class PolylinePath:
    """A reference path through ``points`` (k, 2), k >= 2, travelled from first to last."""

    def __init__(self, points):
        pts = np.asarray(points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"a path needs at least 2 points (x, y); got shape {pts.shape}")
        if len(pts) > MAX_PATH_POINTS:
            raise ValueError(f"a path has at most {MAX_PATH_POINTS:,} points; got {len(pts):,}")
        seg = np.diff(pts, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], length > 1e-9])
        if not np.all(np.isfinite(pts)) or keep.sum() < 2:
            raise ValueError("a path needs at least 2 distinct, finite points (x, y)")
        self.points = pts[keep]
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.seg_dir = seg / self.seg_len[:, None]
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])
        if self.length > MAX_PATH_LENGTH:
            raise ValueError(f"the path is {self.length:,.1f} m long; at most {MAX_PATH_LENGTH:g} m"
                             f" (a drive at 0.28 m/s takes 6 min per 100 m): check its units")

    def project(self, xy) -> tuple[float, float, float]:
        """``(s, lateral_error, path_heading)`` at the nearest point: arc length s (m), the
        signed distance (m, positive to the left of the direction of travel) and the path's
        heading there (rad)."""
        p = np.asarray(xy, np.float64)
        rel = p - self.points[:-1]
        t = np.clip(np.einsum("ij,ij->i", rel, self.seg_dir), 0.0, self.seg_len)
        nearest = self.points[:-1] + t[:, None] * self.seg_dir
        d = np.hypot(*(p - nearest).T)
        i = int(np.argmin(d))
        dx, dy = p - nearest[i]
        ux, uy = self.seg_dir[i]
        # The distance, signed by the cross product (left of the path is positive); at a
        # vertex the offset is not perpendicular to either segment, so the distance is used.
        lateral = math.copysign(float(d[i]), ux * dy - uy * dx)
        return float(self.cum[i] + t[i]), float(lateral), float(math.atan2(uy, ux))

    def point_at(self, s: float) -> tuple[np.ndarray, float]:
        """The point (x, y) and heading at arc length ``s`` (clipped to the path)."""
        s = float(np.clip(s, 0.0, self.length))
        i = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1))
        return (self.points[i] + (s - self.cum[i]) * self.seg_dir[i],
                float(math.atan2(self.seg_dir[i][1], self.seg_dir[i][0])))


#: The shortest path on which every scenario's obstacle can be placed as
#: :meth:`MobileRobotEnv._spawn` requires (measured: 7 of 1,000 seeds fail at 3.0 m, 1 at
#: 3.2 m, none at 3.5 m).
MIN_PATH_LENGTH = 3.5
#: The longest path and the most points a path may have: 100 m is 6 min at 0.28 m/s (a drive's
#: time limit is 1.5x that, about 27,000 control steps, each projecting onto every segment), so
#: a drive, its figures and its GIF stay within seconds and megabytes.
MAX_PATH_LENGTH = 100.0
MAX_PATH_POINTS = 10_000
#: The longest drive a time limit may ask for, s.
MAX_TIME_LIMIT = 3600.0


def make_path(kind: str | Sequence = "straight") -> PolylinePath:
    """``straight`` (6 m along x), ``curved`` (an S-bend over 6 m), a list of (x, y) points, or the
    name of a JSON file holding such a list."""
    if isinstance(kind, str):
        if kind == "straight":
            return PolylinePath([[0.0, 0.0], [6.0, 0.0]])
        if kind == "curved":  # y = 0.8 sin(2 pi x / 6): smallest radius of curvature 1.14 m
            x = np.linspace(0.0, 6.0, 121)
            return PolylinePath(np.stack([x, 0.8 * np.sin(2 * np.pi * x / 6.0)], axis=1))
        if Path(kind).is_file():
            return PolylinePath(json.loads(Path(kind).read_text()))
        raise ValueError(f"unknown path {kind!r}: use 'straight', 'curved', a list of (x, y)"
                         " points or a JSON file of them")
    return PolylinePath(kind)


#: Length of every drawn path, m (the fixed ones' too): the obstacle crosses it within 0.8 of
#: it, and the time limit is 1.5x its time at v_ref.
FAMILY_LENGTH = 6.0
#: Spacing of the points of a drawn curve, m.
FAMILY_STEP = 0.05


def _curve(heading_of_s) -> PolylinePath:
    """The path from (0, 0) whose heading at arc length s is ``heading_of_s(s)`` (vectorised),
    integrated at :data:`FAMILY_STEP` over :data:`FAMILY_LENGTH`."""
    s = np.arange(0.0, FAMILY_LENGTH + FAMILY_STEP / 2, FAMILY_STEP)
    th = heading_of_s(s[:-1] + FAMILY_STEP / 2)  # midpoint rule
    steps = FAMILY_STEP * np.stack([np.cos(th), np.sin(th)], axis=1)
    return PolylinePath(np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)]))


def training_path(rng: np.random.Generator) -> PolylinePath:
    """A path of the training family, one kind drawn per episode with equal odds: straight;
    an arc of curvature +-[0.1, 0.4] 1/m; an S-curve, heading A cos(2 pi s / L) with A in
    [0.2, 0.6] rad and L in [4, 8] m (curvature at most 0.94 1/m); a polyline of 1.2-2.5 m
    segments turning +-[15, 45] degrees at each corner. The sharpest of them asks 0.26 rad/s
    of the robot at v_ref, well inside its turn-rate limit (1.5 rad/s)."""
    kind = int(rng.integers(4))
    if kind == 0:
        return PolylinePath([[0.0, 0.0], [FAMILY_LENGTH, 0.0]])
    if kind == 1:
        k = float(rng.uniform(0.1, 0.4)) * float(rng.choice([-1.0, 1.0]))
        return _curve(lambda s: k * s)
    if kind == 2:
        amp = float(rng.uniform(0.2, 0.6)) * float(rng.choice([-1.0, 1.0]))
        wave = float(rng.uniform(4.0, 8.0))
        return _curve(lambda s: amp * np.sin(2 * np.pi * s / wave))
    points, heading, total = [np.zeros(2)], 0.0, 0.0
    while total < FAMILY_LENGTH:
        length = min(float(rng.uniform(1.2, 2.5)), FAMILY_LENGTH - total)
        points.append(points[-1] + length * np.array([math.cos(heading), math.sin(heading)]))
        total += length
        heading += math.radians(float(rng.uniform(15.0, 45.0))) * float(rng.choice([-1.0, 1.0]))
    return PolylinePath(points)


def heldout_path(rng: np.random.Generator) -> PolylinePath:
    """A path of the held-out family, a kind no policy trains on: a wandering curve whose
    heading is the sum of two sines, a_i sin(2 pi s / L_i + phi_i) with a_i in [0.15, 0.4]
    rad, L_i in [3, 9] m and random phases (curvature at most 1.68 1/m)."""
    amps = rng.uniform(0.15, 0.4, 2)
    waves = rng.uniform(3.0, 9.0, 2)
    phases = rng.uniform(0.0, 2 * np.pi, 2)
    return _curve(lambda s: sum(a * (np.sin(2 * np.pi * s / w + f) - np.sin(f))
                                for a, w, f in zip(amps, waves, phases)))


#: Path families: a path drawn per episode (at reset, from the episode's seed, before the
#: obstacles), for ``MobileRobotEnv(path=NAME)``.
PATH_FAMILIES = {"random": training_path, "heldout": heldout_path}


@dataclass
class Obstacle:
    """A disc moving at a steady velocity, present from time ``t_appear`` on."""
    start: np.ndarray      # position at t_appear, m
    velocity: np.ndarray   # m/s
    t_appear: float
    radius: float

    def position(self, t: float) -> np.ndarray:
        return self.start + self.velocity * (t - self.t_appear)

    def present(self, t: float) -> bool:
        return t >= self.t_appear


class MobileRobotEnv(gym.Env):
    """Path tracking with moving obstacles (see the module docstring).

    ``path``: see :func:`make_path`, or the name of a path family (:data:`PATH_FAMILIES`),
    which draws the episode's path at each reset. ``preview``: distances along the path, m,
    whose points the observation also holds, in the robot's frame (:data:`PREVIEW_OBS`; none
    by default, v0-v3's observation). ``n_obstacles``: obstacles per episode, each appearing
    at a random time and crossing the path ahead of where a robot at ``v_ref`` would be, from a
    random direction, at a speed in ``obstacle_speed``. ``n_observed``: nearest obstacles in
    the observation. ``time_limit``: seconds (default: the path at ``v_ref`` plus 50%).
    ``perturb``: a :class:`Perturbation` (or a mapping of its fields) of the plant;
    ``domain_randomization``: draw one per episode from :data:`RANDOMIZATION` instead. The
    scenario (path, obstacles) of a seed is the same with and without them; the reward's
    action costs are on the commanded actions."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, path="straight", n_obstacles: int = 1, n_observed: int = 1,
                 obstacle_speed: tuple[float, float] = (0.1, 0.3), time_limit: float | None = None,
                 params: RobotParams = RobotParams(), weights: RewardWeights = RewardWeights(),
                 render_mode: str | None = None, perturb=None, domain_randomization: bool = False,
                 preview: Sequence[float] = (), residual: float = 0.0):
        self.p, self.weights = params, weights
        self.residual = float(residual)
        if not 0.0 <= self.residual <= 2.0:
            raise ValueError(f"residual must be in [0, 2] (the correction's bound as a share of"
                             f" each command's bound; 0: no base controller); got {residual}")
        self.preview = tuple(float(d) for d in preview)
        if any(not (d > 0 and math.isfinite(d)) for d in self.preview):
            raise ValueError(f"preview distances must be positive (m); got {list(preview)}")
        self.nominal = perturbation(perturb)
        self.domain_randomization = bool(domain_randomization)
        self.perturb = self.nominal
        self.family = path if isinstance(path, str) and path in PATH_FAMILIES else None
        # a family's first draw stands in until the first reset (its length is the family's)
        self.path = (PATH_FAMILIES[self.family](np.random.default_rng(0)) if self.family
                     else make_path(path))
        self.n_obstacles, self.n_observed = int(n_obstacles), int(n_observed)
        if self.n_obstacles and self.path.length < MIN_PATH_LENGTH:
            raise ValueError(f"the path is {self.path.length:.2f} m long; a scenario with an"
                             f" obstacle needs at least {MIN_PATH_LENGTH:g} m (the obstacle"
                             " crosses it 3 s or more ahead, appearing 1.5 m clear of the"
                             " robot)")
        self.obstacle_speed = tuple(obstacle_speed)
        if time_limit is not None and not 0 < time_limit <= MAX_TIME_LIMIT:
            raise ValueError(f"time_limit must be in (0, {MAX_TIME_LIMIT:g}] s; got {time_limit}")
        self.time_limit = time_limit or 1.5 * self.path.length / params.v_ref
        self.render_mode = render_mode
        n = (len(OBS_NAMES) + len(OBSTACLE_OBS) * self.n_observed + 2 * len(self.preview)
             + (len(RESIDUAL_OBS) if self.residual else 0))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)
        bound = (self.residual or 1.0) * np.array([params.a_max, params.alpha_max], np.float32)
        self.action_space = gym.spaces.Box(-bound, bound)
        #: the commands' bounds (the action space's, but for a residual task's corrections)
        self.command_low = np.array([-params.a_max, -params.alpha_max], np.float32)
        self.command_high = -self.command_low
        self._base_command = np.zeros(2)
        if self.residual:
            from .classical import PurePursuit

            self._classical = PurePursuit()
        self.state = np.zeros(5)
        self._previous_command = np.zeros(2)
        self.t = 0.0
        self.obstacles: list[Obstacle] = []
        self.trace: list[np.ndarray] = []

    # --- episode --------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        if self.family:
            self.path = PATH_FAMILIES[self.family](rng)
        (x, y), heading = self.path.point_at(0.0)
        self.state = np.array([x, y, heading, 0.0, 0.0])  # at rest, on the path
        self.t = 0.0
        self.obstacles = [self._spawn(rng) for _ in range(self.n_obstacles)]
        self.trace = [self.state.copy()]
        # drawn after the scenario, so a seed's path and obstacles do not depend on them
        self.perturb = self._randomized(rng) if self.domain_randomization else self.nominal
        x = self.perturb.obstacle_speed_change
        self._speed_changes = [
            (o.t_appear + float(rng.uniform(0.0, 6.0)), 1.0 + float(rng.uniform(-x, x)))
            if x > 0 else (math.inf, 1.0) for o in self.obstacles]
        self._queue = [np.zeros(2)] * self.perturb.action_delay
        self._previous_command = np.zeros(2)
        if self.residual:
            self._classical.reset()
            self._base_command = self._classical_command()
        return self._noisy(self._obs()), self._info()

    def _randomized(self, rng) -> Perturbation:
        lo, hi = RANDOMIZATION["action_delay"]
        draws = {k: float(rng.uniform(a, b)) for k, (a, b) in RANDOMIZATION.items()
                 if k != "action_delay"}
        return Perturbation(action_delay=int(rng.integers(lo, hi + 1)), **draws)

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        sd = self.perturb.obs_noise
        if sd == 0:
            return obs
        return (obs + sd * self.np_random.standard_normal(obs.shape)).astype(np.float32)

    def _spawn(self, rng) -> Obstacle:
        """An obstacle that reaches the path at the point a robot at v_ref would reach at the
        same moment, coming from a random direction at a random steady speed. It appears at
        least 2 m from that point and at least 1.5 m clear of where the robot is then, so a
        controller always has time to react (drawn again until both hold)."""
        p = self.p
        for _ in range(100):
            t_cross = float(rng.uniform(3.0, max(3.5, 0.8 * self.path.length / p.v_ref)))
            cross, _ = self.path.point_at(p.v_ref * t_cross)
            direction = rng.uniform(0, 2 * np.pi)
            speed = rng.uniform(*self.obstacle_speed)
            velocity = speed * np.array([math.cos(direction), math.sin(direction)])
            t_appear = max(0.0, t_cross - max(float(rng.uniform(4.0, 8.0)), 2.0 / speed))
            start = cross - velocity * (t_cross - t_appear)
            robot_then, _ = self.path.point_at(p.v_ref * t_appear)
            clear = np.hypot(*(start - robot_then)) - p.robot_radius - p.obstacle_radius
            if clear >= 1.5 and np.hypot(*(start - cross)) >= 2.0 - 1e-9:
                return Obstacle(start, velocity, t_appear, p.obstacle_radius)
        raise ValueError(f"no obstacle of this scenario could be placed on the"
                         f" {self.path.length:.2f} m path (100 draws); use a longer path")

    def step(self, action):
        p, wts = self.p, self.weights
        action = np.asarray(action, np.float64).reshape(2)
        if self.residual:  # the correction, within its bound, on the classical command
            bound = self.residual * np.array([p.a_max, p.alpha_max])
            action = self._base_command + np.clip(action, -bound, bound)
        a = float(np.clip(action[0], -p.a_max, p.a_max))
        al = float(np.clip(action[1], -p.alpha_max, p.alpha_max))
        command = np.array([a, al])
        self.state = unicycle_step(self.state, self._plant_action(command), p)
        self.t += p.dt
        self._change_obstacle_speeds()
        self.trace.append(self.state.copy())
        s, lat, path_heading = self.path.project(self.state[:2])
        head = float(wrap(self.state[2] - path_heading))
        v_along = self.state[3] * math.cos(head)  # speed along the path: circling is not progress
        gap = self.min_gap()
        ahead = self.predicted_gap(wts.horizon, closing_only=wts.closing_only)
        near = min(1.0, max(0.0, 1.0 - ahead / wts.safe_gap)) if wts.safe_gap > 0 else 0.0
        clear = min(1.0, max(0.0, ahead / wts.clear_gap))
        speed = wts.speed * (clear if wts.speed_clear else 1.0)
        reward = -(wts.lateral * lat**2 + wts.heading * head**2 + speed * (v_along - p.v_ref) ** 2
                   + wts.acc * (a / p.a_max) ** 2 + wts.alpha * (al / p.alpha_max) ** 2
                   + wts.proximity * near**2)
        change = (command - self._previous_command) / [p.a_max, p.alpha_max]
        if wts.action_rate:
            reward -= wts.action_rate * float(change @ change)
        if wts.action_rate_l1:
            reward -= wts.action_rate_l1 * float(
                np.sum(np.sqrt(change**2 + wts.rate_width**2) - wts.rate_width))
        self._previous_command = command
        if wts.lateral_excess:
            reward -= wts.lateral_excess * max(0.0, abs(lat) - wts.excess_start)
        if wts.lateral_l1 or wts.end_lateral or wts.lateral_clear:
            off = math.hypot(lat, wts.l1_width) - wts.l1_width
            ramp = (min(1.0, max(0.0, 1.0 - (self.path.length - s) / wts.end_distance))
                    if wts.end_lateral else 0.0)
            reward -= (wts.lateral_l1 + wts.end_lateral * ramp + wts.lateral_clear * clear) * off
        collided = gap < 0.0
        left = abs(lat) > p.corridor
        done_path = s >= self.path.length - 0.05
        if collided:
            reward -= wts.collision_penalty
        elif left:
            reward -= wts.corridor_penalty
        terminated = collided or left or done_path
        truncated = not terminated and self.t >= self.time_limit - 1e-9
        info = self._info(s=s, lat=lat)
        info.update(command=command, collision=collided, left_corridor=left and not collided,
                    success=done_path and not collided and not left)
        if self.residual:
            self._base_command = self._classical_command()
        return (self._noisy(self._obs((s, lat, path_heading))), float(reward), terminated,
                truncated, info)

    def _classical_command(self) -> np.ndarray:
        """The classical controller's command for the current state (the residual task's base)."""
        return np.asarray(self._classical(None, self), np.float64)

    def _plant_action(self, command: np.ndarray) -> np.ndarray:
        """What the drive does with a command: delayed, clipped to the perturbed bounds, scaled
        by the speed gain (the command itself when nothing is perturbed)."""
        q = self.perturb
        if q.action_delay:
            self._queue.append(command)
            command = self._queue.pop(0)
        if q.accel_scale != 1.0:
            bound = q.accel_scale * np.array([self.p.a_max, self.p.alpha_max])
            command = np.clip(command, -bound, bound)
        return command * q.speed_gain

    def _change_obstacle_speeds(self) -> None:
        for k, (when, factor) in enumerate(self._speed_changes):
            if self.t >= when:
                o = self.obstacles[k]
                # rebased at the change, so position() stays one straight segment from here
                o.start, o.t_appear = o.position(self.t), self.t
                o.velocity = o.velocity * factor
                self._speed_changes[k] = (math.inf, 1.0)

    # --- observation ----------------------------------------------------------------------------
    def min_gap(self) -> float:
        """Smallest distance between the robot's and a present obstacle's circles (inf if none)."""
        return self.predicted_gap(0.0)

    def predicted_gap(self, horizon: float, closing_only: bool = False) -> float:
        """Smallest gap between the robot's and a present obstacle's circles within
        ``horizon`` s if both kept their current velocities (inf if none is present); with
        ``horizon`` 0, the gap now. ``closing_only``: obstacles moving apart from the robot
        (relative velocity away from it) are left out, as if absent."""
        x, y, th, v, _ = self.state
        own = v * np.array([math.cos(th), math.sin(th)])
        best = math.inf
        for o in self.obstacles:
            if not o.present(self.t):
                continue
            d0 = o.position(self.t) - np.array([x, y])
            dv = o.velocity - own
            if closing_only and float(d0 @ dv) >= 0.0:
                continue
            t_star = float(np.clip(-(d0 @ dv) / max(float(dv @ dv), 1e-12), 0.0, horizon))
            best = min(best, float(np.hypot(*(d0 + dv * t_star))) - o.radius - self.p.robot_radius)
        return best

    def _obs(self, projection: tuple[float, float, float] | None = None) -> np.ndarray:
        """The observation; ``projection``: the state's ``path.project``, if already known."""
        p = self.p
        x, y, th, v, w = self.state
        s, lat, path_heading = projection or self.path.project((x, y))
        _, ahead = self.path.point_at(s + p.lookahead)
        out = [lat, float(wrap(th - path_heading)), float(wrap(ahead - th)),
               s / self.path.length, v, w]
        c, sn = math.cos(th), math.sin(th)
        seen = sorted((o for o in self.obstacles if o.present(self.t)),
                      key=lambda o: float(np.hypot(*(o.position(self.t) - self.state[:2]))))
        for k in range(self.n_observed):
            if k >= len(seen):
                out += [0.0] * len(OBSTACLE_OBS)
                continue
            o = seen[k]
            d = o.position(self.t) - self.state[:2]
            rel_v = o.velocity - v * np.array([c, sn])
            out += [c * d[0] + sn * d[1], -sn * d[0] + c * d[1],
                    c * rel_v[0] + sn * rel_v[1], -sn * rel_v[0] + c * rel_v[1],
                    float(wrap(math.atan2(o.velocity[1], o.velocity[0]) - th)),
                    float(np.hypot(*d)) - o.radius - p.robot_radius, 1.0]
        for dist in self.preview:  # the path ahead as a pure-pursuit controller sees it
            (px, py), _ = self.path.point_at(s + dist)
            dx, dy = px - x, py - y
            out += [c * dx + sn * dy, -sn * dx + c * dy]
        if self.residual:  # the base command, in units of each bound (RESIDUAL_OBS)
            out += [self._base_command[0] / p.a_max, self._base_command[1] / p.alpha_max]
        return np.asarray(out, np.float32)

    def _info(self, s=None, lat=None) -> dict:
        if s is None:
            s, lat, _ = self.path.project(self.state[:2])
        obstacles = [(o.position(self.t).tolist(), o.present(self.t)) for o in self.obstacles]
        return {"t": self.t, "state": self.state.tolist(), "progress": s, "lateral_error": lat,
                "obstacles": obstacles}

    def config(self) -> dict:
        return {"params": asdict(self.p), "weights": asdict(self.weights),
                "path_length": self.path.length, "path_family": self.family,
                "preview": list(self.preview), "residual": self.residual,
                "n_obstacles": self.n_obstacles,
                "time_limit": self.time_limit}

    # --- drawing --------------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return render_frame(self.path, self.trace, self.obstacles, self.t, self.p)


def render_frame(path: PolylinePath, trace, obstacles, t: float, p: RobotParams,
                 size: int = 400) -> np.ndarray:
    """An RGB image (size, size, 3) uint8: path (grey), robot trace (blue), robot (blue disc
    with a heading tick), present obstacles (red discs)."""
    pts = path.points
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    scale = (size - 1) / float(max(hi - lo))
    img = np.full((size, size, 3), 255, np.uint8)

    def to_px(xy):
        q = (np.asarray(xy) - lo) * scale
        return q[..., 0], (size - 1) - q[..., 1]

    def line(a, b, color, width=1):
        n = int(max(2, np.hypot(*(np.subtract(b, a))) * scale * 2))
        xs, ys = to_px(np.linspace(a, b, n))
        for dx in range(-width + 1, width):
            for dy in range(-width + 1, width):
                img[np.clip((ys + dy).astype(int), 0, size - 1),
                    np.clip((xs + dx).astype(int), 0, size - 1)] = color

    def disc(center, radius, color):
        cx, cy = to_px(center)
        yy, xx = np.mgrid[0:size, 0:size]
        img[(xx - cx) ** 2 + (yy - cy) ** 2 <= (radius * scale) ** 2] = color

    for a, b in zip(pts[:-1], pts[1:]):
        line(a, b, (150, 150, 150), 2)
    trace = np.asarray(trace)
    if len(trace) > 1:
        xs, ys = to_px(trace[:, :2])
        img[np.clip(ys.astype(int), 0, size - 1), np.clip(xs.astype(int), 0, size - 1)] = (90, 140, 230)
    for o in obstacles:
        if o.present(t):
            disc(o.position(t), o.radius, (220, 60, 60))
    x, y, th = trace[-1][:3]
    disc((x, y), p.robot_radius, (40, 90, 200))
    line((x, y), (x + p.robot_radius * math.cos(th), y + p.robot_radius * math.sin(th)),
         (255, 255, 255), 2)
    return img


ENV_ID = "dsact/MobileRobot-v0"


#: The same task with a perturbation drawn per episode from :data:`RANDOMIZATION`.
RANDOMIZED_ENV_ID = "dsact/MobileRobotRandomized-v0"

#: The v1 reward: the v0 weights plus the absolute lateral cost (``lateral_l1`` 0.3, equal to
#: the squared cost's weight, so it doubles the cost of a 1 m detour and quadruples that of
#: staying 0.3 m off the path). The scenarios and the plant are v0's.
REJOIN_WEIGHTS = RewardWeights(lateral_l1=0.3)
ENV_ID_V1 = "dsact/MobileRobot-v1"
RANDOMIZED_ENV_ID_V1 = "dsact/MobileRobotRandomized-v1"

#: The v2 reward: v1's plus the end-of-path lateral cost (``end_lateral`` 2.0 over the last
#: 1.5 m: 0.3 m off the path at its end costs 0.5 per step, 18x v1's lateral costs there).
END_REJOIN_WEIGHTS = replace(REJOIN_WEIGHTS, end_lateral=2.0)
ENV_ID_V2 = "dsact/MobileRobot-v2"

#: The v3 reward: v2's plus the action-rate cost (``action_rate`` 0.05: a jump from one bound
#: to the other costs 0.2 in that step, a smooth drive's changes almost nothing).
SMOOTH_WEIGHTS = replace(END_REJOIN_WEIGHTS, action_rate=0.05)
ENV_ID_V3 = "dsact/MobileRobot-v3"

#: The v4 reward: v3's plus tracking where nothing needs avoiding (``lateral_clear`` 1.0: 0.3 m
#: off the path in the clear costs 0.25 per step, 0.1 m 0.06, where v3 charged 0.12 and 0.02).
TRACK_WEIGHTS = replace(SMOOTH_WEIGHTS, lateral_clear=1.0)
#: v4: a path drawn per episode from the training family (:func:`training_path`), the path
#: 0.5, 1 and 2 m ahead in the observation, the v4 reward.
ENV_ID_V4 = "dsact/MobileRobot-v4"
V4_PREVIEW = (0.5, 1.0, 2.0)

#: The v5 reward: v4's with the proximity cost and ``lateral_clear``'s gap on closing obstacles
#: only (``closing_only``) and ``lateral_clear`` 2.0 (0.3 m off the path once the obstacle has
#: passed costs 0.5 per step): v4's seeds either avoided and stayed out (lateral 0.35 m, rejoined
#: 0.2) or tracked and collided (0.2 collisions); here the return pays from the moment it is
#: safe. Measured (docs/robot.md, "v5"): two seeds track at 0.06-0.11 m and collide on 0.30-0.56
#: of the drives, so v5 is no candidate; it stays for the comparison.
PASSING_WEIGHTS = replace(TRACK_WEIGHTS, lateral_clear=2.0, closing_only=True)
#: v5: v4's paths and observation, the v5 reward.
ENV_ID_V5 = "dsact/MobileRobot-v5"

#: The v6 reward: v4's with ``closing_only`` alone (``lateral_clear`` stays 1.0): v5 changed the
#: gap, the clearance weight and (in its runs) gamma at once; this one changes the gap only.
CLOSING_WEIGHTS = replace(TRACK_WEIGHTS, closing_only=True)
#: v6: v4's paths and observation, the v6 reward.
ENV_ID_V6 = "dsact/MobileRobot-v6"

#: The v7 reward: v6's with a four times dearer action rate (``action_rate`` 0.2: a jump from
#: one bound to the other costs 0.8 in that step, the same change spread over 8 steps 0.1) and a
#: cap on the detour's width (``lateral_excess`` 1.0 beyond 0.7 m: 0.9 m off the path costs 0.2
#: more per step). v6's best seeds were behind the classical controller on the action rates
#: (1/3-1/2 of its rates, not 1/4: a full-scale angular step when the obstacle appears) and on
#: the widest detour (0.91-1.51 m against 0.74 m).
NARROW_WEIGHTS = replace(CLOSING_WEIGHTS, action_rate=0.2, lateral_excess=1.0)
#: v7: v4's paths and observation, the v7 reward.
ENV_ID_V7 = "dsact/MobileRobot-v7"


#: The v8 reward: v7's with the speed term excused while an obstacle closes in (``speed_clear``)
#: and the action-rate cost in the form of the rate row (``action_rate_l1`` 3.0 on the smoothed
#: |change| per step in bound units, in place of v7's squared ``action_rate``). At 1.0 the
#: classical controller's changes (1.24 m/s^3 and 6.48 rad/s^3 on the straight test set) cost
#: 32 of its drive's 519-719 (``benchmarks/robot_reward_terms.py classical --env
#: dsact/MobileRobot-v8``, scenario 10000, straight and random paths), too little to pay for
#: halving them; at 3.0 they cost about as much as its squared lateral error.
YIELD_WEIGHTS = replace(NARROW_WEIGHTS, speed_clear=True, action_rate=0.0, action_rate_l1=3.0)
#: v8, the residual task: the action is a correction of at most half of each bound added to the
#: classical controller's command (:class:`~dsact.envs.classical.PurePursuit`, run inside the
#: env), which the observation ends with (:data:`RESIDUAL_OBS`); v4's paths and preview, the v8
#: reward. A policy whose actions are zero drives as the classical controller does.
ENV_ID_V8 = "dsact/MobileRobot-v8"
V8_RESIDUAL = 0.5


def register() -> None:
    for env_id, kwargs in ((ENV_ID, {}), (RANDOMIZED_ENV_ID, {"domain_randomization": True}),
                           (ENV_ID_V1, {"weights": REJOIN_WEIGHTS}),
                           (RANDOMIZED_ENV_ID_V1, {"weights": REJOIN_WEIGHTS,
                                                   "domain_randomization": True}),
                           (ENV_ID_V2, {"weights": END_REJOIN_WEIGHTS}),
                           (ENV_ID_V3, {"weights": SMOOTH_WEIGHTS}),
                           (ENV_ID_V4, {"weights": TRACK_WEIGHTS, "path": "random",
                                        "preview": V4_PREVIEW}),
                           (ENV_ID_V5, {"weights": PASSING_WEIGHTS, "path": "random",
                                        "preview": V4_PREVIEW}),
                           (ENV_ID_V6, {"weights": CLOSING_WEIGHTS, "path": "random",
                                        "preview": V4_PREVIEW}),
                           (ENV_ID_V7, {"weights": NARROW_WEIGHTS, "path": "random",
                                        "preview": V4_PREVIEW}),
                           (ENV_ID_V8, {"weights": YIELD_WEIGHTS, "path": "random",
                                        "preview": V4_PREVIEW, "residual": V8_RESIDUAL})):
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=MobileRobotEnv, max_episode_steps=None,
                         kwargs=kwargs)
