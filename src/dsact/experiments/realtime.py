"""The policy as the robot's controller, in real time (``dsact deploy run``): the numpy
runtime acts at a fixed rate on the simulated robot, and the drive reports its deadlines,
jitter and outcome beside the action latency."""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..envs.robot import MobileRobotEnv, RobotParams
from ..policy.deploy import summary
from ..policy.export import export_npz, load_any
from ..policy.runtime import NumpyPolicy
from .robot import check_robot_policy, policy_observation


#: A cycle is late when the time from its start to the next cycle's start exceeds the
#: period by more than this share of it (at 50 Hz: 2 ms, ten times Linux's usual wake-up
#: latency), or, for the last cycle, when its work ends after its deadline.
LATE_TOLERANCE = 0.1


def run_realtime(source: str | Path, hz: float | None = None, seconds: float | None = None,
                 seed: int = 10_000, path: str = "straight", which: str = "final") -> dict:
    """Drive ``dsact/MobileRobot-v0`` in real time with the numpy runtime, as the robot's
    controller would: every 1/hz s read the observation, compute the action, step the plant
    (the simulator stands in for the robot) by 1/hz simulated seconds, sleep to the next
    deadline. ``hz`` defaults to the env's control rate (50 Hz, the rate policies are trained
    at); another rate runs the plant at that period, so simulated time is wall time and
    ``seconds`` (stop early; default: one drive) counts both. Reports the action latency,
    missed deadlines (late cycles, :data:`LATE_TOLERANCE`), the jitter of the cycle starts
    and the drive's outcome."""
    policy = load_any(source, which)
    seen = policy_observation(policy)
    check_robot_policy(policy, source, path=path, **seen)
    with tempfile.TemporaryDirectory() as d:
        runtime = (policy if isinstance(policy, NumpyPolicy) else
                   NumpyPolicy.load(export_npz(policy, Path(d) / "p.npz")))
    params = RobotParams()
    hz = 1.0 / params.dt if hz is None else float(hz)
    env = MobileRobotEnv(path=path, params=replace(params, dt=1.0 / hz), **seen)
    obs, _ = env.reset(seed=seed)
    period = 1.0 / hz
    latency, starts, info, done = [], [], {}, False
    deadline = time.perf_counter()
    last_overran = False
    while not done:
        start = time.perf_counter()
        starts.append(start)
        deadline += period
        action = runtime(obs)
        latency.append(time.perf_counter() - start)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc or (seconds is not None and env.t >= seconds - 1e-9)
        now = time.perf_counter()
        last_overran = now > deadline
        if last_overran:
            deadline = now  # start the next cycle at once, from here
        else:
            time.sleep(deadline - now)
    ms = np.asarray(latency) * 1e3
    intervals = np.diff(starts) * 1e3 if len(starts) > 1 else np.zeros(1)
    late_after = period * 1e3 * (1 + LATE_TOLERANCE)
    missed = int(np.sum(np.diff(starts) * 1e3 > late_after)) + int(last_overran)
    outcome = ("success" if info.get("success") else "collision" if info.get("collision") else
               "left the corridor" if info.get("left_corridor") else "stopped")
    return {"policy": str(source), "hz": hz, "trained_hz": 1.0 / params.dt,
            "cycles": len(latency), "missed_deadlines": missed,
            **summary("action", ms), "period_ms": round(period * 1e3, 3),
            "late_after_ms": round(late_after, 3),
            "jitter_ms": round(float(np.std(intervals)), 4),
            "max_period_ms": round(float(np.max(intervals)), 4), "outcome": outcome,
            "drive_s": round(env.t, 2)}
