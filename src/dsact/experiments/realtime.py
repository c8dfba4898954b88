"""The policy as the robot's controller, in real time (``dsact deploy run``): the numpy
runtime acts at a fixed rate on the simulated robot, and the drive reports its deadlines,
jitter and outcome beside the action latency."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..envs.robot import MobileRobotEnv, RobotParams
from ..policy.deploy import numpy_runtime, one_core, summary
from ..policy.export import load_any
from .robot import check_robot_policy, drive_settings, policy_controller, policy_observation


#: A cycle is late when the time from its start to the next cycle's start exceeds the
#: period by more than this share of it (at 50 Hz: 2 ms, ten times Linux's usual wake-up
#: latency), or, for the last cycle, when its work ends after its deadline.
LATE_TOLERANCE = 0.1


def run_realtime(source: str | Path, hz: float | None = None, seconds: float | None = None,
                 seed: int = 10_000, path: str = "straight", which: str = "final") -> dict:
    """Drive the robot env in real time with the numpy runtime, as the robot's
    controller would: every 1/hz s read the observation, compute the action (on the residual
    task, the classical command plus the policy's correction), step the plant
    (the simulator stands in for the robot) by 1/hz simulated seconds, sleep to the next
    deadline. ``hz`` defaults to the env's control rate (50 Hz, the rate policies are trained
    at); another rate runs the plant at that period, so simulated time is wall time and
    ``seconds`` (stop early; default: one drive) counts both. Reports the action latency,
    missed deadlines (late cycles, :data:`LATE_TOLERANCE`), the jitter of the cycle starts
    and the drive's outcome."""
    policy = load_any(source, which)
    seen = policy_observation(policy)
    check_robot_policy(policy, source, path=path, **seen)
    env_kwargs, residual = drive_settings(seen)
    runtime = numpy_runtime(policy)
    params = RobotParams()
    hz = 1.0 / params.dt if hz is None else float(hz)
    env = MobileRobotEnv(path=path, params=replace(params, dt=1.0 / hz), **env_kwargs)
    # a residual policy's cycle runs the classical controller too, inside the timed action
    controller = policy_controller(runtime, residual)
    obs, _ = env.reset(seed=seed)
    if residual:
        controller.reset()
    period = 1.0 / hz
    latency, starts, info, done = [], [], {}, False
    deadline = time.perf_counter()
    last_overran = False
    while not done:
        start = time.perf_counter()
        starts.append(start)
        deadline += period
        action = controller(obs, env)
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
            "drive_s": round(env.t, 2), "progress_m": round(float(info.get("progress", 0.0)), 3)}


def residual_cycle_latency(source: str | Path, calls: int = 10_000, which: str = "final") -> dict:
    """For a policy of the residual task (``dsact/MobileRobot-v8``): the latency of a whole
    control cycle's action, the classical controller's command for the robot's state plus the
    numpy runtime's correction (:class:`~dsact.envs.classical.ResidualController`), and of the
    classical controller alone, over the states of seeded drives (scenarios 10000 on, straight
    path) until ``calls`` cycles are timed, on one pinned core; {} for any other policy."""
    from ..envs.classical import PurePursuit

    policy = load_any(source, which)
    env_kwargs, residual = drive_settings(policy_observation(policy))
    if not residual:
        return {}
    controller, alone = policy_controller(numpy_runtime(policy), residual), PurePursuit()
    cycle, classical = [], []
    with one_core():
        seed = 10_000
        while len(cycle) < calls + 200:  # the first 200: warm-up
            env = MobileRobotEnv(**env_kwargs)
            obs, _ = env.reset(seed=seed)
            controller.reset()
            alone.reset()
            done = False
            while not done and len(cycle) < calls + 200:
                t = time.perf_counter()
                alone(None, env)
                t1 = time.perf_counter()
                action = controller(obs, env)
                t2 = time.perf_counter()
                classical.append(t1 - t)
                cycle.append(t2 - t1)
                obs, _, term, trunc, _ = env.step(action)
                done = term or trunc
            seed += 1
    return {"residual": residual,
            **summary("classical", np.asarray(classical[200:]) * 1e3),
            **summary("residual_cycle", np.asarray(cycle[200:]) * 1e3)}
