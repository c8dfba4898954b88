"""The robot application's evaluation: seeded scenarios, a classical controller as the anchor,
and the metrics of ``dsact robot eval``.

The classical controller is :class:`~dsact.envs.classical.PurePursuit` (pure pursuit with
reactive avoidance); the residual robot task (``dsact/MobileRobot-v8``) runs it inside the env.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..envs.classical import PurePursuit, ResidualController
from ..envs.geometry import wrap
from ..envs.robot import MobileRobotEnv, RobotParams
from ..runs.outputs import save_figure, writing

FREE_GAP = 1.0  # m: "free stretches" are the steps with every obstacle this far away or more
REJOINED = 0.1  # m: a drive ends back on the path when its last lateral error is this or less


#: An action within this share of its half-range of a bound counts as at the bound.
AT_BOUND = 0.01


def smoothness(actions: np.ndarray, low, high, dt: float) -> dict:
    """How much a drive's actions chatter: per action dimension, the mean rate of change
    mean |a_t - a_{t-1}| / dt (action units per second: m/s^2 per s for the acceleration,
    rad/s^2 per s for the angular one), and the share of steps at which the action is at
    one of its bounds (within :data:`AT_BOUND` of the half-range), after clipping to them."""
    a = np.clip(np.asarray(actions, np.float64), low, high)
    half = (np.asarray(high, np.float64) - np.asarray(low, np.float64)) / 2
    rate = (np.mean(np.abs(np.diff(a, axis=0)), axis=0) / dt if len(a) > 1
            else np.zeros(a.shape[1]))
    at_bound = (np.minimum(a - low, high - a) <= AT_BOUND * half).mean(axis=0)
    return {"action_rate": rate, "at_bound_share": at_bound}


def run_scenario(controller: Callable, seed: int, **env_kwargs) -> dict:
    """One seeded drive; returns its outcome, errors and trace (times in s, lengths in m)."""
    env = MobileRobotEnv(**env_kwargs)
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    lat, speed_err, free_speed_err, actions = [], [], [], []
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(np.asarray(controller(obs, env), np.float32))
        actions.append(info["command"])  # the drive's command (on v8: base + correction)
        lat.append(abs(info["lateral_error"]))
        err = abs(env.state[3] - env.p.v_ref)
        speed_err.append(err)
        if env.min_gap() >= FREE_GAP:
            free_speed_err.append(err)
        done = term or trunc
    smooth = smoothness(actions, env.command_low, env.command_high, env.p.dt)
    return {"seed": seed, "success": bool(info["success"]), "collision": bool(info["collision"]),
            "left_corridor": bool(info["left_corridor"]), "timeout": bool(trunc and not term),
            "time_s": env.t, "mean_lateral_error": float(np.mean(lat)),
            "max_lateral_error": float(np.max(lat)), "final_lateral_error": float(lat[-1]),
            "mean_free_speed_error": float(np.mean(free_speed_err)) if free_speed_err else math.nan,
            "action_rate": smooth["action_rate"], "at_bound_share": smooth["at_bound_share"],
            "trace": np.asarray(env.trace), "actions": np.asarray(actions),
            "obstacles": env.obstacles, "path": env.path}


def evaluate(controller: Callable, scenarios: int, first_seed: int = 10_000,
             progress: bool = False, **env_kwargs) -> dict:
    """Success rate (no collision, path completed), collision rate, lateral errors, speed error
    on the free stretches, time to complete, the share of drives that succeed back on the
    path (within :data:`REJOINED` of it at the end: ``rejoined_rate``) and the actions'
    smoothness (:func:`smoothness`, means over the drives), over ``scenarios`` seeded drives
    (``progress``: a progress bar on stderr). A mean over no drive (the time to complete when
    none succeeded) is NaN."""
    from tqdm.auto import tqdm

    seeds = tqdm(range(first_seed, first_seed + scenarios), desc="scenarios", unit="drive",
                 disable=not progress, leave=False)
    runs = [run_scenario(controller, seed, **env_kwargs) for seed in seeds]
    done = [r["time_s"] for r in runs if r["success"]]
    rejoined = [r["final_lateral_error"] <= REJOINED for r in runs if r["success"]]
    rate = np.mean([r["action_rate"] for r in runs], axis=0)
    at_bound = np.mean([r["at_bound_share"] for r in runs], axis=0)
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
        "rejoined_rate": float(np.sum(rejoined) / scenarios),
        "accel_rate_m_s3": float(rate[0]), "angular_accel_rate_rad_s3": float(rate[1]),
        "at_bound_share": float(np.mean(at_bound)),
    }


def check_robot_policy(policy, source, **env_kwargs) -> None:
    """Refuse, with a :class:`ConfigError`, a loaded policy (:func:`dsact.policy.export.load_any`)
    whose observations are not those of ``MobileRobotEnv(**env_kwargs)``: one trained on
    another env (Pendulum, CarRacing) would fail in its first step, after the set-up."""
    from ..errors import ConfigError
    from ..policy.export import player_info

    info = player_info(policy)
    want = MobileRobotEnv(**env_kwargs).observation_space.shape
    if tuple(info["obs_shape"]) != tuple(want):
        raise ConfigError(f"{source} is a policy for {info['env_id']} (observations"
                          f" {tuple(info['obs_shape'])}); the robot commands take one trained on"
                          f" dsact/MobileRobot-v0 (observations {tuple(want)})")


def policy_observation(policy) -> dict:
    """The env settings that shape a robot policy's observation, from the registration of
    the env it was trained on (v4's ``preview`` of the path, v8's ``residual``; none for v0-v3), so that it is
    evaluated on any path with the observation it was trained with."""
    import gymnasium as gym

    from ..envs.robot import register
    from ..policy.export import player_info

    register()  # the robot's versions, whichever module imported this one
    env_id = player_info(policy)["env_id"]
    kwargs = gym.registry[env_id].kwargs if env_id in gym.registry else {}
    seen = {"preview": tuple(kwargs["preview"])} if kwargs.get("preview") else {}
    return {**seen, "residual": kwargs["residual"]} if kwargs.get("residual") else seen


def policy_controller(act: Callable, residual: float = 0.0) -> Callable:
    """A controller from a policy ``act(obs) -> action`` (a dsact Policy or NumpyPolicy);
    ``residual`` > 0: a policy of the residual task, whose actions correct the classical
    controller's command (:class:`~dsact.envs.classical.ResidualController`, on the plain env)."""
    if residual:
        return ResidualController(act, residual, RobotParams())
    return lambda obs, env: act(obs)


def drive_settings(seen: dict) -> tuple[dict, float]:
    """``(env_kwargs, residual)`` from :func:`policy_observation`'s settings: the plain env a
    policy drives (its preview) and the residual bound its controller takes (0: none)."""
    env_kwargs = dict(seen)
    return env_kwargs, float(env_kwargs.pop("residual", 0.0))


def load_robot_policy(source, which: str = "final", path: str | None = None):
    """``(act, observation)``: the policy at ``source`` (anything
    :func:`dsact.policy.export.load_any` opens) and the env settings its observation needs
    (:func:`policy_observation`), refused in one line before any drive starts if it is not a
    robot policy (:class:`ConfigError`) or ``path`` is not a path (``ValueError``)."""
    from ..policy.export import load_any

    act = load_any(source, which)
    seen = policy_observation(act)
    check_robot_policy(act, source, **({"path": path} if path else {}), **seen)
    return act, seen


def controller_from_spec(spec: str, path: str | None = None):
    """``(name, make_controller, observation)`` for a controller named on a command line:
    ``classical`` (:class:`PurePursuit`) or ``NAME=POLICY`` (a run directory, policy file,
    checkpoint or exported ``.npz``, as :func:`load_robot_policy` opens). ``make_controller()``
    gives a fresh controller for each evaluation; ``observation`` goes to the env with the
    path. A spec of neither form is a :class:`ConfigError`."""
    from ..errors import ConfigError

    if spec == "classical":
        return "classical", PurePursuit, {}
    name, sep, source = spec.partition("=")
    if not (sep and name and source):
        raise ConfigError(f"{spec!r}: a controller is classical or NAME=POLICY")
    act, seen = load_robot_policy(source, path=path)
    env_kwargs, residual = drive_settings(seen)
    return name, (lambda: policy_controller(act, residual)), env_kwargs


# --- the paper's figures -------------------------------------------------------------------------

KEY_TIMES = (0.0, 4.0, 8.0, 12.0, 16.0)  # s: the paper's key frames


#: The files :func:`drive_figures` writes into its folder.
FIGURE_FILES = {"trajectory": "trajectory.png", "states": "states.png",
                "keyframes": "keyframes.png", "gif": "drive.gif"}


def drive_figures(controller: Callable, out_dir, seed: int = 10_000, title: str = "",
                  gif_every: float = 0.2, **env_kwargs) -> dict:
    """One seeded drive drawn as the paper draws it; returns the written paths:
    ``trajectory.png`` (robot and obstacle positions every 0.5 s, so point density shows
    speed), ``states.png`` (v, w, lateral and heading error, both actions against time),
    ``keyframes.png`` (t = 0, 4, 8, 12, 16 s) and ``drive.gif``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = run_scenario(controller, seed, **env_kwargs)
    params = MobileRobotEnv(**env_kwargs).p
    outcome = "success" if r["success"] else ("collision" if r["collision"] else "no success")
    name = f"{title + ': ' if title else ''}seed {seed}, {outcome} at {r['time_s']:.1f} s"
    paths = {key: out / FIGURE_FILES[key] for key in FIGURE_FILES}
    for draw, key, dpi in ((_trajectory_figure, "trajectory", 120), (_states_figure, "states", 120),
                           (_keyframes_figure, "keyframes", 100)):
        fig = draw(plt, r, params, name)
        save_figure(fig, paths[key], dpi=dpi)
        plt.close(fig)
    _drive_gif(r, params, gif_every, paths["gif"])
    return {k: str(v) for k, v in paths.items()} | {"outcome": outcome, "time_s": r["time_s"]}


def _trajectory_figure(plt, r: dict, params, name: str):
    trace, path, dt = r["trace"], r["path"], params.dt
    times = np.arange(len(trace)) * dt
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(*path.points.T, color="0.6", lw=2, label="reference path")
    every = max(1, int(round(0.5 / dt)))
    sc = ax.scatter(*trace[::every, :2].T, c=times[::every], cmap="Blues", s=14,
                    label="robot (every 0.5 s)")
    for o in r["obstacles"]:
        ts = [t for t in times[::every] if o.present(t)]
        if ts:
            pos = np.array([o.position(t) for t in ts])
            ax.scatter(*pos.T, c=ts, cmap="Reds", s=14, marker="s", label="obstacle (every 0.5 s)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(name)
    ax.legend(loc="upper left", fontsize=8)
    fig.colorbar(sc, ax=ax, label="time (s)")
    fig.tight_layout()
    return fig


def _states_figure(plt, r: dict, params, name: str):
    trace, actions, path = r["trace"], r["actions"], r["path"]
    times = np.arange(len(trace)) * params.dt
    proj = [path.project(s[:2]) for s in trace]
    lat = np.array([p[1] for p in proj])
    head = np.array([float(wrap(s[2] - p[2])) for s, p in zip(trace, proj)])

    def action(i):  # one row per state: the last state has no action after it
        return np.r_[actions[:, i], np.nan] if len(actions) else lat * np.nan

    rows = [("v (m/s)", trace[:, 3], params.v_ref), ("w (rad/s)", trace[:, 4], None),
            ("lateral error (m)", lat, 0.0), ("heading error (rad)", head, 0.0),
            ("acceleration (m/s^2)", action(0), None),
            ("angular acceleration (rad/s^2)", action(1), None)]
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 10), sharex=True)
    for ax, (label, values, ref) in zip(axes, rows):
        ax.plot(times, values, lw=1.2)
        if ref is not None:
            ax.axhline(ref, color="0.6", ls="--", lw=1)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(name)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def _frame(r: dict, params, t: float):
    from ..envs.robot import render_frame

    k = min(int(round(t / params.dt)), len(r["trace"]) - 1)
    return render_frame(r["path"], r["trace"][:k + 1], r["obstacles"], k * params.dt, params,
                        size=300)


def _keyframes_figure(plt, r: dict, params, name: str):
    frames = [_frame(r, params, t) for t in KEY_TIMES]
    fig, axes = plt.subplots(1, len(frames), figsize=(3 * len(frames), 3.2))
    for ax, img, t in zip(axes, frames, KEY_TIMES):
        ax.imshow(img)
        ax.set_title(f"t = {t:g} s" + (" (ended)" if t > r["time_s"] else ""))
        ax.axis("off")
    fig.tight_layout()
    return fig


def _drive_gif(r: dict, params, every: float, path) -> None:
    from PIL import Image

    gif = [Image.fromarray(_frame(r, params, t)) for t in np.arange(0.0, r["time_s"] + 1e-9, every)]
    with writing(path) as f:
        gif[0].save(f, format="GIF", save_all=True, append_images=gif[1:],
                    duration=int(every * 1000), loop=0)
