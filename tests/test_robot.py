"""The mobile-robot application: kinematics, path geometry, collisions, reward,
the classical anchor and `dsact robot eval`."""

import json
import math
import subprocess
import sys

from dataclasses import replace

import numpy as np
import pytest

from dsact.cli import main
from dsact.envs import make_env
from dsact.envs.robot import (OBS_NAMES, OBSTACLE_OBS, MobileRobotEnv, Obstacle, PolylinePath,
                              RewardWeights, RobotParams, make_path, unicycle_step, wrap)

from conftest import assert_exports_act_alike

P = RobotParams()


def test_constant_speed_and_turn_rate_trace_a_circle_of_radius_v_over_w():
    state = np.array([0.0, 0.0, 0.0, 0.3, 0.5])
    pts = []
    for _ in range(int(2 * math.pi / 0.5 / P.dt)):  # one revolution
        state = unicycle_step(state, np.zeros(2), P)
        pts.append(state[:2])
    pts = np.array(pts)
    center = np.array([0.0, 0.3 / 0.5])  # turning left from the origin, heading +x
    radii = np.hypot(*(pts - center).T)
    assert np.allclose(radii, 0.6, rtol=0.02), (radii.min(), radii.max())
    assert state[3] == 0.3 and state[4] == 0.5  # zero accelerations keep v and w


def test_acceleration_and_speed_limits_hold_and_heading_wraps():
    state = np.array([0.0, 0.0, 3.1, 0.0, 0.0])
    prev = state
    for _ in range(200):
        state = unicycle_step(state, np.array([5.0, 50.0]), P)  # far beyond the bounds
        assert state[3] - prev[3] <= P.a_max * P.dt + 1e-12
        assert state[4] - prev[4] <= P.alpha_max * P.dt + 1e-12
        assert 0.0 <= state[3] <= P.v_max and abs(state[4]) <= P.w_max
        assert -math.pi <= state[2] < math.pi
        prev = state
    assert state[3] == P.v_max and state[4] == P.w_max
    for _ in range(200):
        state = unicycle_step(state, np.array([-5.0, 0.0]), P)
    assert state[3] == P.v_min  # no reversing
    assert float(wrap(3 * math.pi)) == pytest.approx(-math.pi)


def test_lateral_error_on_a_straight_and_a_bent_path_by_hand():
    straight = PolylinePath([[0, 0], [10, 0]])
    assert straight.project((3.0, 0.5)) == pytest.approx((3.0, 0.5, 0.0))
    assert straight.project((4.0, -0.2)) == pytest.approx((4.0, -0.2, 0.0))  # right: negative
    bent = PolylinePath([[0, 0], [2, 0], [2, 2]])  # a left turn at (2, 0)
    s, lat, heading = bent.project((1.5, 1.0))  # 0.5 from the second leg, on its left
    assert (s, lat, heading) == pytest.approx((3.0, 0.5, math.pi / 2))
    s, lat, _ = bent.project((1.0, -0.3))
    assert (s, lat) == pytest.approx((1.0, -0.3))
    xy, h = bent.point_at(3.0)
    assert np.allclose(xy, [2.0, 1.0]) and h == pytest.approx(math.pi / 2)
    assert bent.length == pytest.approx(4.0)


def test_projection_on_the_curved_path_is_the_nearest_point():
    path = make_path("curved")
    rng = np.random.default_rng(0)
    dense = np.array([path.point_at(s)[0] for s in np.linspace(0, path.length, 20001)])
    for xy in rng.uniform([0.5, -1.0], [5.5, 1.0], (50, 2)):
        s, lat, _ = path.project(xy)
        nearest = np.min(np.hypot(*(dense - xy).T))
        assert abs(abs(lat) - nearest) < 1e-3
        assert np.hypot(*(path.point_at(s)[0] - xy)) == pytest.approx(abs(lat), abs=1e-6)
    with pytest.raises(ValueError, match="at least 2 points"):
        PolylinePath([[0, 0]])
    with pytest.raises(ValueError, match="unknown path"):
        make_path("zigzag")


def _env_at(x=1.0, y=0.0, heading=0.0, v=P.v_ref, w=0.0, obstacle=None, weights=None):
    env = MobileRobotEnv(n_obstacles=0, **({} if weights is None else {"weights": weights}))
    env.reset(seed=0)
    env.state = np.array([x, y, heading, v, w])
    env.obstacles = [] if obstacle is None else [obstacle]
    return env


def test_collision_at_the_exact_contact_distance_and_not_before():
    contact = P.robot_radius + P.obstacle_radius
    for extra, hit in ((1e-4, False), (-1e-4, True)):
        # the robot moves v_ref * dt along x in the step; put the obstacle relative to where it ends
        end_x = 1.0 + P.v_ref * P.dt
        obstacle = Obstacle(np.array([end_x + contact + extra, 0.0]), np.zeros(2), 0.0, P.obstacle_radius)
        env = _env_at(obstacle=obstacle)
        _, reward, terminated, _, info = env.step(np.zeros(2))
        assert info["collision"] is hit and terminated is hit
        assert (reward <= -100.0) is hit


def test_reward_terms_have_their_signs_and_values():
    w = MobileRobotEnv().weights
    env = _env_at()
    assert env.step(np.zeros(2))[1] == pytest.approx(0.0, abs=1e-12)  # on the path, at v_ref
    env = _env_at(y=0.5)
    assert env.step(np.zeros(2))[1] == pytest.approx(-w.lateral * 0.25)
    env = _env_at(v=0.0)
    r = env.step(np.zeros(2))[1]
    assert r == pytest.approx(-w.speed * P.v_ref**2)
    env = _env_at()
    r = env.step(np.array([0.0, P.alpha_max]))[1]  # full angular acceleration
    expected_heading = P.alpha_max * P.dt * P.dt  # the heading error it causes in one step
    assert r == pytest.approx(-w.alpha - w.heading * expected_heading**2, rel=1e-6)
    env = _env_at(y=P.corridor + 0.1)
    _, r, terminated, _, info = env.step(np.zeros(2))
    assert terminated and info["left_corridor"] and r < -w.corridor_penalty
    end_x = 1.0 + P.v_ref * P.dt  # where the robot is after the step
    gap = w.safe_gap / 2
    near = Obstacle(np.array([end_x + P.robot_radius + P.obstacle_radius + gap, 0.0]), np.zeros(2),
                    0.0, P.obstacle_radius)
    # the obstacle moves away at the robot's speed: the gap stays as it is now
    near = Obstacle(near.start - [P.v_ref * P.dt, 0.0], np.array([P.v_ref, 0.0]), 0.0,
                    P.obstacle_radius)  # where it is after the step: as above
    r = _env_at(obstacle=near).step(np.zeros(2))[1]
    assert r == pytest.approx(-w.proximity * 0.25, rel=1e-6)  # (1 - gap / safe_gap)^2 = 1/4
    far = Obstacle(np.array([end_x + 0.65 + w.safe_gap + 0.01, 0.0]), np.zeros(2), 0.0, 0.3)
    assert _env_at(obstacle=far, weights=replace(w, horizon=0.0)).step(np.zeros(2))[1] == \
        pytest.approx(0.0, abs=1e-12)


def test_the_v1_rejoin_cost_is_the_smoothed_absolute_lateral_error():
    from dsact.envs.robot import ENV_ID_V1, REJOIN_WEIGHTS
    w = REJOIN_WEIGHTS
    assert replace(w, lateral_l1=0.0) == RewardWeights()  # v0's weights otherwise
    for y in (0.0, 0.02, 0.3, -1.0):
        r0 = _env_at(y=y).step(np.zeros(2))[1]
        r1 = _env_at(y=y, weights=w).step(np.zeros(2))[1]
        cost = w.lateral_l1 * (np.sqrt(y**2 + w.l1_width**2) - w.l1_width)  # by hand
        assert r1 == pytest.approx(r0 - cost, abs=1e-12)
    # at 0.3 m off the path it charges about 3x the squared cost, as its docstring says
    assert w.lateral_l1 * (np.hypot(0.3, w.l1_width) - w.l1_width) > 2.5 * w.lateral * 0.3**2
    env = make_env(ENV_ID_V1).unwrapped
    assert env.weights == w and not env.domain_randomization
    from dsact.envs.robot import RANDOMIZED_ENV_ID_V1
    env = make_env(RANDOMIZED_ENV_ID_V1).unwrapped
    assert env.weights == w and env.domain_randomization


def test_the_v2_end_cost_ramps_up_over_the_last_stretch_of_the_path():
    from dsact.envs.robot import END_REJOIN_WEIGHTS, ENV_ID_V2, REJOIN_WEIGHTS
    w = END_REJOIN_WEIGHTS
    assert replace(w, end_lateral=0.0) == REJOIN_WEIGHTS  # v1's weights otherwise
    length = MobileRobotEnv().path.length  # the straight path along x from 0
    for x, share in ((1.0, 0.0), (length - 1.5 - 0.1, 0.0), (length - 0.75, 0.5),
                     (length - 0.3, 0.8)):
        for y in (0.0, 0.3, -0.6):
            r1 = _env_at(x=x, y=y, weights=REJOIN_WEIGHTS).step(np.zeros(2))[1]
            r2 = _env_at(x=x, y=y, weights=w).step(np.zeros(2))[1]
            s_after = x + P.v_ref * P.dt  # where the step ends along the path
            ramp = min(1.0, max(0.0, 1.0 - (length - s_after) / w.end_distance))  # by hand
            assert ramp == pytest.approx(share, abs=0.01)
            cost = w.end_lateral * ramp * (np.hypot(y, w.l1_width) - w.l1_width)
            assert r2 == pytest.approx(r1 - cost, abs=1e-12)
    assert make_env(ENV_ID_V2).unwrapped.weights == w
    with pytest.raises(ValueError, match="end_distance must be positive"):
        RewardWeights(end_distance=0.0)


def test_the_v3_action_rate_cost_charges_each_change_of_the_command():
    from dsact.envs.robot import END_REJOIN_WEIGHTS, ENV_ID_V3, SMOOTH_WEIGHTS
    w = SMOOTH_WEIGHTS
    assert replace(w, action_rate=0.0) == END_REJOIN_WEIGHTS  # v2's weights otherwise
    commands = [[0.5, -1.0], [0.5, -1.0], [-1.0, 3.0], [2.0, -9.0]]  # the last one is clipped
    envs = [_env_at(weights=END_REJOIN_WEIGHTS), _env_at(weights=w)]
    previous = np.zeros(2)
    for c in commands:
        r2, r3 = (e.step(np.array(c))[1] for e in envs)
        applied = np.clip(c, [-P.a_max, -P.alpha_max], [P.a_max, P.alpha_max])
        change = (applied - previous) / [P.a_max, P.alpha_max]  # by hand
        assert r3 == pytest.approx(r2 - w.action_rate * np.sum(change**2), abs=1e-12)
        previous = applied
    assert make_env(ENV_ID_V3).unwrapped.weights == w


def test_the_proximity_cost_looks_ahead_along_both_velocities():
    w = MobileRobotEnv().weights
    assert w.horizon > 2.0
    end_x = 1.0 + P.v_ref * P.dt
    radii = P.robot_radius + P.obstacle_radius
    # 0.8 m ahead, still: a collision 2.9 s away at v_ref costs the full proximity weight now
    ahead = Obstacle(np.array([end_x + radii + 0.8, 0.0]), np.zeros(2), 0.0, P.obstacle_radius)
    assert _env_at(obstacle=ahead).step(np.zeros(2))[1] == pytest.approx(-w.proximity, rel=1e-6)
    # ... and nothing when the gap is still above safe_gap at the end of the look-ahead
    short = replace(w, horizon=1.0)
    assert _env_at(obstacle=ahead, weights=short).step(np.zeros(2))[1] == \
        pytest.approx(0.0, abs=1e-12)
    # crossing 1 m ahead, timed to pass 0.25 m clear of the robot's circle at closest approach
    t_cross = 1.0 / P.v_ref
    miss = Obstacle(np.array([end_x + 1.0, -(radii + 0.25) - 0.2 * t_cross]),
                    np.array([0.0, 0.2]), 0.0, P.obstacle_radius)
    env = _env_at(obstacle=miss)
    gap = env.predicted_gap(w.horizon)
    r = env.step(np.zeros(2))[1]
    # one step later, what the env computed: the closest approach by hand for the same state
    x, y = env.state[:2]
    d0 = miss.position(env.t) - np.array([x, y])
    dv = miss.velocity - np.array([P.v_ref, 0.0])
    t_star = np.clip(-(d0 @ dv) / (dv @ dv), 0.0, w.horizon)
    by_hand = np.hypot(*(d0 + dv * t_star)) - radii
    assert 0.0 < by_hand < w.safe_gap and gap == pytest.approx(by_hand, abs=0.01)
    assert r == pytest.approx(-w.proximity * (1 - by_hand / w.safe_gap) ** 2, rel=1e-6)


def test_reaching_the_end_of_the_path_is_success_and_the_time_limit_truncates():
    env = _env_at(x=5.99)
    _, _, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and not truncated and info["success"]
    env = MobileRobotEnv(n_obstacles=0, time_limit=0.1)
    env.reset(seed=0)
    for _ in range(4):
        assert env.step(np.zeros(2))[3] is False
    assert env.step(np.zeros(2))[3] is True  # 5 steps of 0.02 s


def test_observation_layout_and_obstacle_spawning():
    env = MobileRobotEnv(n_obstacles=2, n_observed=2)
    assert env.observation_space.shape == (len(OBS_NAMES) + 2 * len(OBSTACLE_OBS),)
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
        for o in env.obstacles:
            robot_then, _ = env.path.point_at(P.v_ref * o.t_appear)
            assert np.hypot(*(o.start - robot_then)) - 2 * 0.325 >= 1.5 - 1e-9
    env = _env_at(obstacle=Obstacle(np.array([3.0, 1.0]), np.array([0.0, -0.2]), 0.0, 0.3))
    obs = env.step(np.zeros(2))[0]
    k = len(OBS_NAMES)
    dx, dy, dvx, dvy, rel_heading, gap, present = obs[k:k + len(OBSTACLE_OBS)]
    assert present == 1.0 and dx == pytest.approx(3.0 - 1.0 - P.v_ref * P.dt, abs=1e-5)
    assert dy == pytest.approx(1.0 - 0.2 * P.dt, abs=1e-5)
    assert (dvx, dvy) == pytest.approx((-P.v_ref, -0.2), abs=1e-5)
    assert rel_heading == pytest.approx(-math.pi / 2, abs=1e-5)
    assert gap == pytest.approx(math.hypot(dx, dy) - 0.65, abs=1e-5)
    assert obs[OBS_NAMES.index("v")] == pytest.approx(P.v_ref)
    later = Obstacle(np.array([3.0, 1.0]), np.zeros(2), 5.0, 0.3)  # not there yet
    env = _env_at(obstacle=later)
    assert env.step(np.zeros(2))[0][k + len(OBSTACLE_OBS) - 1] == 0.0


def test_render_draws_path_robot_and_obstacles():
    env = MobileRobotEnv(render_mode="rgb_array")
    env.reset(seed=1)
    env.t = max(env.t, env.obstacles[0].t_appear)
    img = env.render()
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    red = (img[..., 0] > 200) & (img[..., 1] < 100)
    blue = (img[..., 2] > 180) & (img[..., 0] < 100)
    assert red.sum() > 50 and blue.sum() > 50


def test_the_env_is_registered_and_imports_without_jax():
    code = ("import sys; sys.modules['jax'] = None\n"
            "from dsact.envs import make_env\n"
            "env = make_env('dsact/MobileRobot-v0'); obs, _ = env.reset(seed=0)\n"
            "print(obs.shape, env.action_space.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(13,) (2,)"


@pytest.mark.slow
def test_the_classical_controller_and_robot_eval(tmp_path, capsys):
    from dsact.experiments.robot import PurePursuit, evaluate
    res = evaluate(PurePursuit(), 20)
    assert res["success_rate"] >= 0.7, res  # measured: 0.88 on 50 scenarios
    still = evaluate(lambda obs, env: np.zeros(2), 3)  # standing still never completes
    assert still["success_rate"] == 0.0 and still["timeout_rate"] == 1.0
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "3", "--json",
                 "--out", str(tmp_path / "r.json")]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert {"success_rate", "collision_rate", "mean_lateral_error_m", "max_lateral_error_m",
            "mean_free_speed_error_m_s", "mean_time_to_complete_s", "accel_rate_m_s3",
            "angular_accel_rate_rad_s3", "at_bound_share", "rejoined_rate"} <= set(printed)
    assert still["accel_rate_m_s3"] == 0.0 and still["at_bound_share"] == 0.0
    assert still["rejoined_rate"] == 0.0  # a drive that never ends is not back on the path
    # the classical controller ends its successful drives on the path (measured 1.00 here)
    assert 0.5 * res["success_rate"] <= res["rejoined_rate"] <= res["success_rate"]
    assert json.loads((tmp_path / "r.json").read_text()) == printed
    assert main(["robot", "eval", "--scenarios", "3"]) == 2  # dsac needs a policy
    assert "needs a POLICY" in capsys.readouterr().err


def test_the_papers_figures_of_one_drive(tmp_path):
    from PIL import Image

    from dsact.experiments.robot import PurePursuit, drive_figures
    res = drive_figures(PurePursuit(), tmp_path, seed=10_003, title="classical")
    assert res["outcome"] == "success"
    for key in ("trajectory", "states", "keyframes", "gif"):
        assert (tmp_path / res[key].split("/")[-1]).stat().st_size > 5000, key
    gif = Image.open(res["gif"])
    assert gif.n_frames == int(res["time_s"] / 0.2) + 1  # a frame every 0.2 s of the drive


def _robot_policy_file(tmp_path):
    import jax

    from dsact import registry
    from dsact.config import build_config
    from dsact.envs import EnvSpec
    from dsact.policy.jax_policy import Policy

    env = MobileRobotEnv()
    cfg = build_config(env_id="dsact/MobileRobot-v0", hidden_sizes=(32, 32))
    spec = EnvSpec("dsact/MobileRobot-v0", (13,), "float32", tuple(env.action_space.low.tolist()),
                   tuple(env.action_space.high.tolist()))
    algo = registry.make_algorithm("dsac-t", cfg.algo, 13, env.action_space.low, env.action_space.high)
    policy = Policy(algo, algo.init(jax.random.PRNGKey(0)).actor, spec,
                    {"config": cfg.to_dict(), "env": spec.to_dict()})
    return policy.save(tmp_path / "robot_policy.msgpack")


def test_deploy_run_drives_the_robot_in_real_time(tmp_path, capsys):
    from dsact.experiments.realtime import run_realtime
    res = run_realtime(_robot_policy_file(tmp_path), hz=50.0, seconds=0.5)
    assert res["cycles"] == 25 and 0 <= res["missed_deadlines"] <= 25
    assert 0 < res["action_median_ms"] <= res["action_p99_ms"] <= res["action_max_ms"]
    assert res["period_ms"] == 20.0 and res["max_period_ms"] >= 19.0  # it sleeps to each deadline
    assert main(["deploy", "run", str(tmp_path / "robot_policy.msgpack"), "--seconds", "0.2",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cycles"] == 10


@pytest.mark.slow
def test_the_v0_policy_keeps_its_measured_success_rate():
    """policies/MobileRobot-v0_dsac-t.msgpack (shipped before the v2 one; DSAC-T, seed
    1, paper protocol,
    the checkpoint at 200,000 iterations) succeeded in all of the first 20 scenarios with no
    collision, and in 0.95 of 100 (the anchor: 0.86), its actions changing at 0.82 m/s^3 and
    1.93 rad/s^3 on the 20 (the anchor: 1.24 and 6.48 on 50); the test allows three scenarios
    of drift across machines, and a quarter more on the rates."""
    from pathlib import Path

    from dsact.experiments.robot import evaluate
    from dsact.policy.jax_policy import Policy

    policy = Policy.load(Path(__file__).parents[1] / "policies" / "MobileRobot-v0_dsac-t.msgpack")
    assert policy.spec.env_id == "dsact/MobileRobot-v0"
    res = evaluate(lambda obs, env: policy(obs), 20)
    assert res["success_rate"] >= 0.85 and res["collision_rate"] <= 0.05, res
    assert res["accel_rate_m_s3"] <= 1.03 and res["angular_accel_rate_rad_s3"] <= 2.4, res


#: The shipped policy's table on the first 20 test scenarios of each path family (measured with
#: ``dsact robot eval policies/MobileRobot-v2_dsac-t.msgpack --path P --scenarios 20``): success,
#: collisions, mean lateral error (m), rejoined within 0.1 m, action rates (m/s^3, rad/s^3).
SHIPPED_TABLE = {
    "straight": (1.00, 0.00, 0.516, 0.15, 0.140, 0.435),
    "curved": (0.80, 0.00, 0.485, 0.05, 0.555, 1.328),
    "random": (1.00, 0.00, 0.528, 0.05, 0.255, 0.719),
    "heldout": (0.95, 0.00, 0.474, 0.10, 0.286, 0.811),
}


def _assert_pinned(res: dict, pinned: tuple) -> None:
    """Within drift across machines: 3 of 20 drives on the rates of outcomes, 1 on collisions,
    10% on the lateral error, a quarter on the action rates."""
    success, collision, lateral, rejoined, accel, angular = pinned
    assert abs(res["success_rate"] - success) <= 0.15, res
    assert abs(res["collision_rate"] - collision) <= 0.05, res
    assert abs(res["mean_lateral_error_m"] - lateral) <= 0.1 * lateral, res
    assert abs(res["rejoined_rate"] - rejoined) <= 0.15, res
    assert abs(res["accel_rate_m_s3"] - accel) <= 0.25 * accel, res
    assert abs(res["angular_accel_rate_rad_s3"] - angular) <= 0.25 * angular, res


@pytest.mark.slow
@pytest.mark.parametrize("path", ["curved", "random", "heldout"])
def test_the_shipped_policy_keeps_its_table_on_each_path_family(path):
    from pathlib import Path

    from dsact.experiments.robot import evaluate
    from dsact.policy.jax_policy import Policy

    policy = Policy.load(Path(__file__).parents[1] / "policies" / "MobileRobot-v2_dsac-t.msgpack")
    _assert_pinned(evaluate(lambda obs, env: policy(obs), 20, path=path), SHIPPED_TABLE[path])


@pytest.mark.slow
def test_the_shipped_policy_keeps_its_figures_and_its_exports_act_alike(tmp_path):
    """policies/MobileRobot-v2_dsac-t.msgpack (DSAC-T, seed 1, trained on the v2 reward from
    the v1 run's 200,000-iteration checkpoint, 250,000 iterations) succeeded in all of the first
    20 scenarios with no collision, its actions changing at 0.140 m/s^3 and 0.435 rad/s^3 (the
    v0 policy 0.82 and 1.93): :data:`SHIPPED_TABLE`'s straight row. Its npz and ONNX exports
    act as it does on a drive's observations."""
    from pathlib import Path

    from dsact.experiments.robot import evaluate
    from dsact.policy.jax_policy import Policy

    policy = Policy.load(Path(__file__).parents[1] / "policies" / "MobileRobot-v2_dsac-t.msgpack")
    assert policy.spec.env_id == "dsact/MobileRobot-v2"
    res = evaluate(lambda obs, env: policy(obs), 20)
    _assert_pinned(res, SHIPPED_TABLE["straight"])
    env = MobileRobotEnv()
    obs, _ = env.reset(seed=10_000)
    seen = []
    for _ in range(400):
        seen.append(obs)
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            break
    seen = np.array(seen, np.float32)
    assert_exports_act_alike(policy, seen, policy(seen), tmp_path)


def test_smoothness_by_hand():
    from dsact.experiments.robot import smoothness
    low, high, dt = np.array([-1.0, -3.0]), np.array([1.0, 3.0]), 0.02
    # acceleration chatters between its bounds; the angular one ramps by 0.06 a step
    actions = np.array([[1.0, 0.0], [-1.0, 0.06], [1.0, 0.12], [-1.0, 0.18]])
    s = smoothness(actions, low, high, dt)
    np.testing.assert_allclose(s["action_rate"], [2.0 / dt, 0.06 / dt])
    np.testing.assert_allclose(s["at_bound_share"], [1.0, 0.0])
    # within 1% of the half-range of a bound counts; clipped actions count as at the bound
    s = smoothness(np.array([[0.995, -2.98], [5.0, 2.9]]), low, high, dt)
    np.testing.assert_allclose(s["at_bound_share"], [1.0, 0.5])
    assert smoothness(np.array([[0.3, 0.1]]), low, high, dt)["action_rate"].tolist() == [0.0, 0.0]


# --- the sim-to-real gap, simulated ----------------------------------------------------------

def _drive(env, actions, seed=3):
    env.reset(seed=seed)
    states = []
    for a in actions:
        env.step(np.asarray(a, np.float32))
        states.append(env.state.copy())
    return np.array(states)


def test_the_action_delay_applies_each_command_that_many_steps_later():
    actions = [[1.0, 0.5], [0.2, -1.0], [-0.5, 0.0], [0.0, 0.0], [0.0, 0.0]]
    nominal = _drive(MobileRobotEnv(), actions)
    delayed = _drive(MobileRobotEnv(perturb={"action_delay": 2}), actions)
    # the first two steps apply zero; from then on the speeds are the nominal ones shifted
    np.testing.assert_allclose(delayed[:2, 3:], 0.0)
    np.testing.assert_allclose(delayed[2:, 3:], nominal[:3, 3:], atol=1e-12)


def test_accel_scale_and_speed_gain_change_what_the_drive_delivers():
    p = RobotParams()
    env = MobileRobotEnv(perturb={"accel_scale": 0.5, "speed_gain": 0.8})
    v = _drive(env, [[1.0, -3.0]])[0]
    # clipped to half the bounds, then 80% of it delivered, for one control period
    assert v[3] == pytest.approx(0.5 * p.a_max * 0.8 * p.dt)
    assert v[4] == pytest.approx(-0.5 * p.alpha_max * 0.8 * p.dt)


def test_observation_noise_is_seeded_and_leaves_the_scenario_alone():
    clean, noisy = MobileRobotEnv(), MobileRobotEnv(perturb={"obs_noise": 0.05})
    o1, _ = clean.reset(seed=7)
    o2, _ = noisy.reset(seed=7)
    assert 0.005 < np.std(o2 - o1) < 0.2
    again, _ = MobileRobotEnv(perturb={"obs_noise": 0.05}).reset(seed=7)
    np.testing.assert_array_equal(o2, again)
    assert [o.start.tolist() for o in clean.obstacles] == [o.start.tolist() for o in noisy.obstacles]


def test_an_obstacle_changes_speed_once_and_keeps_its_heading():
    env = MobileRobotEnv(perturb={"obstacle_speed_change": 0.9})
    env.reset(seed=1)
    (o,) = env.obstacles
    v0, (when, factor) = o.velocity.copy(), env._speed_changes[0]
    assert o.t_appear <= when <= o.t_appear + 6.0 and 0.1 <= factor <= 1.9
    while env.t < when + 0.1:
        env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(o.velocity, v0 * factor)
    here = o.position(env.t)
    env.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(o.position(env.t) - here, v0 * factor * env.p.dt, atol=1e-12)


def test_domain_randomization_draws_within_its_ranges_from_the_seed():
    from dsact.envs.robot import RANDOMIZATION, RANDOMIZED_ENV_ID
    env = make_env(RANDOMIZED_ENV_ID).unwrapped
    draws = []
    for seed in range(20):
        env.reset(seed=seed)
        draws.append(env.perturb)
    for name, (lo, hi) in RANDOMIZATION.items():
        values = [getattr(d, name) for d in draws]
        assert lo <= min(values) and max(values) <= hi and len(set(values)) > 1, name
    env.reset(seed=4)
    assert env.perturb == draws[4]  # reproducible from the seed


def test_bad_perturbations_are_one_line_errors(capsys):
    with pytest.raises(ValueError, match="unknown perturbation wind"):
        MobileRobotEnv(perturb={"wind": 1.0})
    with pytest.raises(ValueError, match="action_delay must be an integer"):
        MobileRobotEnv(perturb={"action_delay": 1.5})
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "1",
                 "--perturb", "accel_scale=2"]) == 2
    assert "accel_scale must be a number in [0.001, 1]" in capsys.readouterr().err
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "1",
                 "--perturb", "delay"]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err


def test_robot_eval_under_a_perturbation(capsys):
    assert main(["robot", "eval", "--controller", "classical", "--scenarios", "2", "--json",
                 "--perturb", "action_delay=3", "obs_noise=0.01"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["perturb"] == {"action_delay": 3, "obs_noise": 0.01}


def test_the_task_versions_are_variants_not_out_of_date():
    import warnings
    for env_id in ("dsact/MobileRobot-v0", "dsact/MobileRobot-v1"):
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            make_env(env_id).close()
        assert not [w for w in seen if "out of date" in str(w.message)], env_id


# --- v4: paths drawn per episode, the path ahead in the observation, tracking in the clear ----

def _curvatures(path):
    seg = np.diff(path.points, axis=0)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    return np.diff(heading) / path.seg_len[1:]


def test_the_path_families_draw_what_their_docstrings_say():
    from dsact.envs.robot import FAMILY_LENGTH, heldout_path, training_path
    kinds = {"straight": 0, "curve": 0, "corner": 0}
    for seed in range(200):
        for draw, k_max in ((training_path, 0.94), (heldout_path, 1.68)):
            path = draw(np.random.default_rng(seed))
            assert path.length == pytest.approx(FAMILY_LENGTH, abs=1e-6)
            np.testing.assert_allclose(path.points[0], [0.0, 0.0])
            assert path.point_at(0.0)[1] == pytest.approx(0.0, abs=0.05)  # starts along x
            turns = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(path.points, axis=0).T[::-1]))))
            if draw is heldout_path or len(path.points) > 6:  # a sampled curve
                assert np.max(np.abs(_curvatures(path))) <= k_max + 1e-6
            if draw is training_path:
                if len(path.points) == 2:
                    kinds["straight"] += 1
                elif len(path.points) <= 6:  # a polyline: its corners within 15-45 degrees
                    kinds["corner"] += 1
                    assert np.all((turns > math.radians(15) - 1e-9) & (turns < math.radians(45) + 1e-9))
                else:
                    kinds["curve"] += 1
    assert min(kinds.values()) >= 25  # every kind is drawn (equal odds: 50 of 200 each)
    a, b = training_path(np.random.default_rng(7)), training_path(np.random.default_rng(7))
    np.testing.assert_array_equal(a.points, b.points)  # a seed is one path


def test_the_training_family_bends_both_ways_as_specified():
    """Arcs of curvature +-[0.1, 0.4] 1/m and S-curves whose heading swings +-[0.2, 0.6] rad
    first to either side: each kind is drawn turning left and turning right."""
    from dsact.envs.robot import training_path
    seen = set()
    for seed in range(300):
        path = training_path(np.random.default_rng(seed))
        if len(path.points) <= 6:
            continue  # straight or a polyline
        k = _curvatures(path)
        seg = np.diff(path.points, axis=0)
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        if np.ptp(k) < 1e-3:  # an arc
            assert 0.1 - 1e-3 <= abs(k.mean()) <= 0.4 + 1e-3
            seen.add(("arc", np.sign(k.mean())))
        else:  # an S-curve: heading A sin(2 pi s / L), its peak within the first 2 m
            peak = heading[np.argmax(np.abs(heading))]
            assert 0.2 - 0.01 <= abs(peak) <= 0.6 + 1e-6
            seen.add(("s-curve", np.sign(heading[np.argmax(np.abs(heading) > 0.01)])))
    assert seen == {("arc", 1.0), ("arc", -1.0), ("s-curve", 1.0), ("s-curve", -1.0)}


def test_a_family_env_draws_its_path_from_the_episode_seed():
    env = MobileRobotEnv(path="random")
    env.reset(seed=3)
    first = env.path.points.copy()
    env.reset(seed=4)
    assert not np.array_equal(env.path.points, first) or len(first) == 2
    env.reset(seed=3)
    np.testing.assert_array_equal(env.path.points, first)
    for seed in range(10_000, 10_100):  # every test scenario places its obstacle on its path
        MobileRobotEnv(path="heldout").reset(seed=seed)
        MobileRobotEnv(path="random").reset(seed=seed)


def test_the_preview_is_the_path_ahead_in_the_robots_frame_by_hand():
    from dsact.envs.robot import PREVIEW_OBS
    env = MobileRobotEnv(n_obstacles=0, preview=(0.5, 2.0))
    assert env.observation_space.shape == (len(OBS_NAMES) + len(OBSTACLE_OBS) + 2 * len(PREVIEW_OBS),)
    env.reset(seed=0)
    env.state = np.array([1.0, 0.2, math.pi / 2, 0.0, 0.0])  # 0.2 m left of the x axis, facing +y
    obs = env._obs()
    # the path points at s = 1.5 and 3.0: (1.5, 0) and (3.0, 0); seen from (1.0, 0.2) facing +y,
    # forward is +y and left is -x: (forward, left) = (-0.2, -0.5) and (-0.2, -2.0)
    np.testing.assert_allclose(obs[-4:], [-0.2, -0.5, -0.2, -2.0], atol=1e-6)
    with pytest.raises(ValueError, match="preview distances must be positive"):
        MobileRobotEnv(preview=(0.0,))


def test_the_v4_tracking_cost_applies_in_the_clear_by_hand():
    from dsact.envs.robot import ENV_ID_V4, SMOOTH_WEIGHTS, TRACK_WEIGHTS, V4_PREVIEW
    w = TRACK_WEIGHTS
    assert replace(w, lateral_clear=0.0) == SMOOTH_WEIGHTS  # v3's weights otherwise
    for y in (0.0, 0.1, 0.3, -0.8):
        r3 = _env_at(y=y, weights=SMOOTH_WEIGHTS).step(np.zeros(2))[1]
        r4 = _env_at(y=y, weights=w).step(np.zeros(2))[1]
        cost = w.lateral_clear * (np.hypot(y, w.l1_width) - w.l1_width)  # no obstacle: clear 1
        assert r4 == pytest.approx(r3 - cost, abs=1e-12)
    assert w.lateral_clear * (np.hypot(0.3, w.l1_width) - w.l1_width) == pytest.approx(0.254, abs=1e-3)
    # a still obstacle 0.5 m ahead and 0.75 m clear of the robot's line: the robot will pass it
    # with a gap of 0.75 m, half of clear_gap, so half the cost applies
    radii = P.robot_radius + P.obstacle_radius
    beside = Obstacle(np.array([1.5, 0.3 + radii + 0.75]), np.zeros(2), 0.0, P.obstacle_radius)
    e3 = _env_at(y=0.3, weights=SMOOTH_WEIGHTS, obstacle=beside)
    e4 = _env_at(y=0.3, weights=w, obstacle=beside)
    r3, r4 = e3.step(np.zeros(2))[1], e4.step(np.zeros(2))[1]
    assert e4.predicted_gap(w.horizon) == pytest.approx(0.75, abs=1e-9)
    assert r4 == pytest.approx(r3 - w.lateral_clear * 0.5 * (np.hypot(0.3, w.l1_width) - w.l1_width),
                               abs=1e-9)
    env = make_env(ENV_ID_V4).unwrapped
    assert env.weights == w and env.family == "random" and env.preview == V4_PREVIEW
    assert env.observation_space.shape == (len(OBS_NAMES) + len(OBSTACLE_OBS) + 6,)
    with pytest.raises(ValueError, match="clear_gap must be positive"):
        RewardWeights(clear_gap=0.0)


def test_the_v5_proximity_and_clearance_count_closing_obstacles_only_by_hand():
    from dsact.envs.robot import ENV_ID_V5, PASSING_WEIGHTS, TRACK_WEIGHTS, V4_PREVIEW
    w = PASSING_WEIGHTS
    assert replace(w, lateral_clear=1.0, closing_only=False) == TRACK_WEIGHTS  # v4's otherwise
    radii = P.robot_radius + P.obstacle_radius
    # a still obstacle just passed: behind the robot (which drives +x at v_ref), 0.2 m beside its line
    behind = Obstacle(np.array([0.5, 0.3 + radii + 0.2]), np.zeros(2), 0.0, P.obstacle_radius)
    e5 = _env_at(y=0.3, weights=w, obstacle=behind)
    e4 = _env_at(y=0.3, weights=replace(w, closing_only=False), obstacle=behind)
    r5, r4 = e5.step(np.zeros(2))[1], e4.step(np.zeros(2))[1]
    g = e4.min_gap()
    assert 0.2 < g < w.safe_gap
    assert e4.predicted_gap(w.horizon) == pytest.approx(g, abs=1e-12)  # receding: the gap now
    assert e5.predicted_gap(w.horizon, closing_only=True) == math.inf   # left out
    off = np.hypot(0.3, w.l1_width) - w.l1_width
    near, clear = 1.0 - g / w.safe_gap, g / w.clear_gap
    # v5 charges no proximity and the whole lateral_clear cost; v4's form charges both by the gap
    assert r5 - r4 == pytest.approx(w.proximity * near**2 - w.lateral_clear * (1 - clear) * off,
                                    abs=1e-9)
    assert near > 0.3 and clear < 0.3  # v4's form charged proximity, excused most of the error
    # the same obstacle ahead is closing in: both forms charge alike
    ahead = Obstacle(np.array([1.5, 0.3 + radii + 0.2]), np.zeros(2), 0.0, P.obstacle_radius)
    e5 = _env_at(y=0.3, weights=w, obstacle=ahead)
    e4 = _env_at(y=0.3, weights=replace(w, closing_only=False), obstacle=ahead)
    assert e5.step(np.zeros(2))[1] == pytest.approx(e4.step(np.zeros(2))[1], abs=1e-12)
    assert e5.predicted_gap(w.horizon, closing_only=True) == pytest.approx(0.2, abs=1e-9)
    env = make_env(ENV_ID_V5).unwrapped
    assert env.weights == w and env.family == "random" and env.preview == V4_PREVIEW
    from dsact.envs.robot import CLOSING_WEIGHTS, ENV_ID_V6
    # v6: the closing-only gap with v4's clearance weight, nothing else of v5
    assert CLOSING_WEIGHTS == replace(w, lateral_clear=TRACK_WEIGHTS.lateral_clear)
    assert CLOSING_WEIGHTS.lateral_clear == 1.0 and CLOSING_WEIGHTS.closing_only
    env = make_env(ENV_ID_V6).unwrapped
    assert env.weights == CLOSING_WEIGHTS and env.family == "random" and env.preview == V4_PREVIEW


def test_the_v7_lateral_excess_charges_only_beyond_its_start_by_hand():
    from dsact.envs.robot import CLOSING_WEIGHTS, ENV_ID_V7, NARROW_WEIGHTS, V4_PREVIEW
    w = NARROW_WEIGHTS
    assert replace(w, action_rate=0.05, lateral_excess=0.0) == CLOSING_WEIGHTS  # v6's otherwise
    assert w.action_rate == 0.2 and w.lateral_excess == 1.0 and w.excess_start == 0.7
    for y in (0.0, 0.5, 0.69, 0.9, -1.2):
        r6 = _env_at(y=y, weights=replace(w, lateral_excess=0.0)).step(np.zeros(2))[1]
        r7 = _env_at(y=y, weights=w).step(np.zeros(2))[1]
        cost = {0.0: 0.0, 0.5: 0.0, 0.69: 0.0, 0.9: 0.2, -1.2: 0.5}[y]  # by hand: |y| - 0.7 m
        assert r7 == pytest.approx(r6 - cost, abs=1e-9)
    env = make_env(ENV_ID_V7).unwrapped
    assert env.weights == w and env.family == "random" and env.preview == V4_PREVIEW
    with pytest.raises(ValueError, match="excess_start must be >= 0"):
        RewardWeights(excess_start=-0.1)


def test_robot_eval_takes_the_path_families_and_the_policys_preview(tmp_path, capsys):
    from dsact.experiments.robot import policy_observation
    assert main(["robot", "eval", "--controller", "classical", "--path", "heldout",
                 "--scenarios", "3", "--json", "--no-progress"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["path"] == "heldout" and res["scenarios"] == 3
    from dsact.policy.runtime import NumpyPolicy
    fake = NumpyPolicy.__new__(NumpyPolicy)
    fake.meta, fake.obs_shape = {"env_id": "dsact/MobileRobot-v4"}, (19,)
    import gymnasium as gym
    gym.registry.pop("dsact/MobileRobot-v4", None)  # as in a process that made no robot env yet
    assert policy_observation(fake) == {"preview": (0.5, 1.0, 2.0)}
    fake.meta = {"env_id": "dsact/MobileRobot-v3"}
    assert policy_observation(fake) == {}


def test_the_robot_table_names_each_row_a_policy_falls_behind_on(capsys):
    """benchmarks/robot_robustness.py: ``behind`` by hand (higher / lower / a quarter of the
    classical action rates), then the script end to end on 2 scenarios of two paths."""
    from conftest import benchmark_script

    bench, path = benchmark_script("robot_robustness")
    anchor = {"success_rate": 0.86, "collision_rate": 0.14, "left_corridor_rate": 0.0,
              "mean_lateral_error_m": 0.20, "max_lateral_error_m": 0.9, "rejoined_rate": 0.85,
              "mean_time_to_complete_s": 25.3, "accel_rate_m_s3": 1.2,
              "angular_accel_rate_rad_s3": 6.0}
    assert bench.behind(dict(anchor, accel_rate_m_s3=0.3, angular_accel_rate_rad_s3=1.5),
                        anchor) == []  # level everywhere, rates exactly a quarter
    row = dict(anchor, success_rate=0.85, collision_rate=0.0, mean_lateral_error_m=0.21,
               mean_time_to_complete_s=math.nan, accel_rate_m_s3=0.31,
               angular_accel_rate_rad_s3=1.0)
    assert [c.split(" ")[0] for c in bench.behind(row, anchor)] == ["success", "mean", "accel"]
    out = subprocess.run([sys.executable, str(path), "classical", "--paths", "straight",
                          "random", "--perturbations", "nominal", "action_delay=2",
                          "--scenarios", "2"], capture_output=True, text=True, timeout=300,
                         check=True).stdout
    assert out.count("| classical | straight |") == 3 and out.count("| classical | random |") == 3


def test_the_reward_terms_of_a_drive_add_up_and_price_standing_by_hand(monkeypatch):
    """benchmarks/robot_reward_terms.py: a drive's return split by term; standing at rest on
    the path for 10 steps costs the speed term 20 x 0.28^2 per step and nothing else of note."""
    from conftest import benchmark_script

    from dsact.envs.robot import NARROW_WEIGHTS
    bench, _ = benchmark_script("robot_reward_terms")
    kw = {"path": "straight"}
    t = bench.terms_of(np.zeros((10, 2)), NARROW_WEIGHTS, 10_000, kw)
    assert t["speed"] == pytest.approx(-10 * NARROW_WEIGHTS.speed * P.v_ref**2, rel=1e-9)
    assert t["lateral"] == t["heading"] == t["action_rate"] == t["lateral_excess"] == 0.0
    assert t["total"] == pytest.approx(sum(v for k, v in t.items() if k != "total"), abs=1e-9)
    monkeypatch.setattr(bench, "TERMS", tuple(x for x in bench.TERMS if x != "speed"))
    with pytest.raises(AssertionError, match="do not add up"):
        bench.terms_of(np.zeros((10, 2)), NARROW_WEIGHTS, 10_000, kw)


def test_a_controller_on_a_command_line_is_classical_or_name_equals_policy(tmp_path):
    """experiments.robot.controller_from_spec, the one parser the robot benchmarks share: the
    classical controller, a policy by name, and every malformed spec refused in one line
    before any drive starts."""
    from pathlib import Path

    from dsact.errors import ConfigError
    from dsact.experiments.robot import PurePursuit, controller_from_spec
    from dsact.policy.jax_policy import Policy

    assert controller_from_spec("classical") == ("classical", PurePursuit, {})
    for bad in ("pure-pursuit", "=policies/p.msgpack", "v2="):
        with pytest.raises(ConfigError, match="a controller is classical or NAME=POLICY"):
            controller_from_spec(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        controller_from_spec(f"v9={tmp_path / 'none.msgpack'}")
    shipped = Path(__file__).parents[1] / "policies" / "MobileRobot-v2_dsac-t.msgpack"
    with pytest.raises(ValueError, match="unknown path 'spiral'"):
        controller_from_spec(f"v2={shipped}", path="spiral")
    name, make, seen = controller_from_spec(f"v2={shipped}", path="curved")
    assert name == "v2" and seen == {}  # v2 was trained without a preview of the path
    obs = MobileRobotEnv(path="curved").reset(seed=3)[0]
    np.testing.assert_array_equal(make()(obs, None), Policy.load(shipped)(obs))


def test_the_v8_speed_term_is_excused_while_an_obstacle_closes_in_by_hand():
    from dsact.envs.robot import NARROW_WEIGHTS, YIELD_WEIGHTS
    w = YIELD_WEIGHTS
    assert replace(w, speed_clear=False, action_rate=0.2, action_rate_l1=0.0) == NARROW_WEIGHTS
    radii = P.robot_radius + P.obstacle_radius
    plain = replace(w, action_rate_l1=0.0)  # the speed term alone differs from v7's form below
    for gap, clear in ((0.75, 0.5), (0.3, 0.2), (3.0, 1.0)):
        # an obstacle coming down the path at 0.2 m/s, `gap` clear of the robot's line: it
        # closes in whatever the robot's speed, and its predicted gap is `gap`
        beside = Obstacle(np.array([1.5, radii + gap]), np.array([-0.2, 0.0]), 0.0,
                          P.obstacle_radius)
        for v in (0.0, 0.1, P.v_ref):  # stood still, yielding, at speed
            e8 = _env_at(v=v, weights=plain, obstacle=beside)
            e7 = _env_at(v=v, weights=replace(plain, speed_clear=False), obstacle=beside)
            r8, r7 = e8.step(np.zeros(2))[1], e7.step(np.zeros(2))[1]
            assert e8.predicted_gap(w.horizon, closing_only=True) == pytest.approx(gap, abs=1e-9)
            speed_cost = w.speed * (v - P.v_ref) ** 2  # heading 0: v cos 0 = v; by hand
            assert r8 == pytest.approx(r7 + (1 - clear) * speed_cost, abs=1e-9)
    # no obstacle: the full speed term, as v7
    r8 = _env_at(v=0.0, weights=plain).step(np.zeros(2))[1]
    r7 = _env_at(v=0.0, weights=replace(plain, speed_clear=False)).step(np.zeros(2))[1]
    assert r8 == pytest.approx(r7, abs=1e-12) and r8 < -1.5


def test_the_v8_rate_cost_is_the_smoothed_absolute_change_in_bound_units_by_hand():
    from dsact.envs.robot import YIELD_WEIGHTS
    w = YIELD_WEIGHTS
    assert w.action_rate == 0.0 and w.action_rate_l1 == 3.0
    commands = [[0.5, -1.0], [0.5, -1.0], [-1.0, 3.0], [0.51, 2.97], [2.0, -9.0]]
    envs = [_env_at(weights=replace(w, action_rate_l1=0.0)), _env_at(weights=w)]
    previous = np.zeros(2)
    for c in commands:
        r0, r8 = (e.step(np.array(c))[1] for e in envs)
        applied = np.clip(c, [-P.a_max, -P.alpha_max], [P.a_max, P.alpha_max])
        change = (applied - previous) / [P.a_max, P.alpha_max]  # by hand, per dimension
        cost = w.action_rate_l1 * sum(math.sqrt(d * d + w.rate_width**2) - w.rate_width
                                      for d in change)
        assert r8 == pytest.approx(r0 - cost, abs=1e-12)
        previous = applied
    # linear in |change| well above the width: a change twice as large costs twice as much
    e = _env_at(weights=replace(w, rate_width=1e-9))
    base = e.step(np.zeros(2))[1]
    for scale in (0.1, 0.2):
        e = _env_at(weights=replace(w, rate_width=1e-9))
        e.step(np.zeros(2))
        r = e.step(np.array([scale * P.a_max, 0.0]))[1]
        e0 = _env_at(weights=replace(w, rate_width=1e-9, action_rate_l1=0.0))
        e0.step(np.zeros(2))
        assert e0.step(np.array([scale * P.a_max, 0.0]))[1] - r == pytest.approx(
            w.action_rate_l1 * scale, rel=1e-6)
    assert base <= 0
    with pytest.raises(ValueError, match="rate_width must be positive"):
        RewardWeights(rate_width=0.0)


RESIDUAL_SCENARIOS = [(path, seed) for path in ("straight", "curved", "random", "heldout")
                      for seed in (10_000, 10_003)]


def test_the_residual_task_adds_a_bounded_correction_to_the_classical_command():
    from dsact.envs.classical import PurePursuit
    from dsact.envs.robot import (ENV_ID_V8, RESIDUAL_OBS, V4_PREVIEW, V8_RESIDUAL,
                                  YIELD_WEIGHTS)
    env = make_env(ENV_ID_V8).unwrapped
    assert env.weights == YIELD_WEIGHTS and env.family == "random" and env.preview == V4_PREVIEW
    assert env.residual == V8_RESIDUAL == 0.5
    n = len(OBS_NAMES) + len(OBSTACLE_OBS) + 6 + len(RESIDUAL_OBS)
    assert env.observation_space.shape == (n,)
    assert np.allclose(env.action_space.high, [0.5 * P.a_max, 0.5 * P.alpha_max])
    assert np.allclose(env.command_high, [P.a_max, P.alpha_max])
    # the observation ends with the classical command for this state, in bound units, and the
    # step applies it plus the correction clipped to its bound, then to the command's bound
    e = MobileRobotEnv(path="curved", preview=V4_PREVIEW, residual=0.5)
    shadow = MobileRobotEnv(path="curved", preview=V4_PREVIEW)
    obs, _ = e.reset(seed=10_001)
    shadow.reset(seed=10_001)
    classical = PurePursuit()
    classical.reset()
    rng = np.random.default_rng(0)
    for _ in range(300):
        base = classical(None, shadow).astype(np.float64)
        assert np.allclose(obs[-2:], base / [P.a_max, P.alpha_max], atol=1e-6)
        correction = rng.uniform(-2, 2, 2) * [P.a_max, P.alpha_max]
        bound = 0.5 * np.array([P.a_max, P.alpha_max])
        want = np.clip(base + np.clip(correction, -bound, bound), -e.command_high, e.command_high)
        obs, _, term, trunc, info = e.step(correction)
        assert np.allclose(info["command"], want, atol=1e-12)
        shadow.step(info["command"])
        assert np.array_equal(e.state, shadow.state)
        if term or trunc:
            break
    with pytest.raises(ValueError, match="residual must be in"):
        MobileRobotEnv(residual=-0.1)


@pytest.mark.parametrize("path,seed", RESIDUAL_SCENARIOS)
def test_a_zero_correction_drives_exactly_as_the_classical_controller(path, seed):
    from dsact.envs.robot import V4_PREVIEW, YIELD_WEIGHTS
    from dsact.experiments.robot import PurePursuit, run_scenario
    a = run_scenario(PurePursuit(), seed, path=path, preview=V4_PREVIEW)
    b = run_scenario(lambda obs, env: np.zeros(2, np.float32), seed, path=path,
                     preview=V4_PREVIEW, residual=0.5, weights=YIELD_WEIGHTS)
    assert np.array_equal(a["trace"], b["trace"]) and np.array_equal(a["actions"], b["actions"])
    assert a["success"] == b["success"] and a["collision"] == b["collision"]


def _fresh_v8_controller(zero_mean: bool, key: int = 3):
    """A controller from a freshly initialised ``fast`` DSAC-T actor on v8 (deterministic)."""
    import jax

    from dsact import registry
    from dsact.config.resolve import build_config
    from dsact.envs.robot import ENV_ID_V8
    env = make_env(ENV_ID_V8)
    cfg = build_config(env_id=ENV_ID_V8, protocol="fast", actor_zero_mean=zero_mean)
    algo = registry.make_algorithm("dsac-t", cfg.algo, env.observation_space.shape[0],
                                   env.action_space.low, env.action_space.high)
    state = algo.init(jax.random.PRNGKey(key))
    act, params = algo.make_act_fn(True), algo.policy_actor(state)
    return (lambda obs, e: np.asarray(act(params, obs[None], state.key, 0))[0]), algo, state


def test_a_freshly_initialised_residual_policy_is_the_classical_controller():
    """actor_zero_mean: at step 0 the drive's command equals the classical one to 1e-6 on
    every scenario of a small set, and its evaluation scores the classical row exactly."""
    from dsact.envs.robot import V4_PREVIEW
    from dsact.experiments.robot import PurePursuit, evaluate, run_scenario
    from dsact.networks import deterministic_action
    seen = {"preview": V4_PREVIEW, "residual": 0.5}
    controller, algo, state = _fresh_v8_controller(True)
    obs = np.random.default_rng(0).normal(size=(64, 21)).astype(np.float32)
    assert np.all(np.asarray(deterministic_action(algo.policy_actor(state), obs,
                                                  **algo._policy_kw())) == 0.0)
    for path, seed in RESIDUAL_SCENARIOS:
        a = run_scenario(PurePursuit(), seed, path=path, preview=V4_PREVIEW)
        b = run_scenario(controller, seed, path=path, **seen)
        assert len(a["actions"]) == len(b["actions"])
        assert np.max(np.abs(a["actions"] - b["actions"])) <= 1e-6
    assert (evaluate(controller, 3, path="curved", **seen)
            == evaluate(PurePursuit(), 3, path="curved", preview=V4_PREVIEW))
    # without the setting the untrained actor is no classical controller
    other, _, _ = _fresh_v8_controller(False)
    a = run_scenario(PurePursuit(), 10_000, path="straight", preview=V4_PREVIEW)
    b = run_scenario(other, 10_000, path="straight", **seen)
    assert np.max(np.abs(a["actions"][:10] - b["actions"][:10])) > 1e-3


def _v8_policy_file(tmp_path, zero_mean=True):
    import jax

    from dsact import registry
    from dsact.config import build_config
    from dsact.envs import EnvSpec
    from dsact.envs.robot import ENV_ID_V8
    from dsact.policy.jax_policy import Policy

    env = make_env(ENV_ID_V8)
    n = env.observation_space.shape[0]
    cfg = build_config(env_id=ENV_ID_V8, hidden_sizes=(32, 32), actor_zero_mean=zero_mean)
    spec = EnvSpec(ENV_ID_V8, (n,), "float32", tuple(env.action_space.low.tolist()),
                   tuple(env.action_space.high.tolist()))
    algo = registry.make_algorithm("dsac-t", cfg.algo, n, env.action_space.low,
                                   env.action_space.high)
    policy = Policy(algo, algo.init(jax.random.PRNGKey(0)).actor, spec,
                    {"config": cfg.to_dict(), "env": spec.to_dict()})
    return policy.save(tmp_path / "v8_policy.msgpack")


def test_the_deployed_residual_policy_runs_the_classical_controller_in_its_cycle(tmp_path, capsys):
    """robot eval, the npz export through the numpy runtime, deploy run and deploy bench take
    a v8 policy as the classical command plus its correction: a zero-mean one drives as the
    classical controller does, and one that is not is clipped to its bound around it."""
    from dsact.envs.classical import ResidualController
    from dsact.envs.robot import V4_PREVIEW
    from dsact.experiments.realtime import residual_cycle_latency, run_realtime
    from dsact.experiments.robot import PurePursuit, controller_from_spec, evaluate, run_scenario
    from dsact.policy.export import export_npz
    from dsact.policy.runtime import NumpyPolicy
    source = _v8_policy_file(tmp_path)
    npz = export_npz(__import__("dsact.policy.export", fromlist=["load_any"]).load_any(source),
                     tmp_path / "v8.npz")
    classical = evaluate(PurePursuit(), 2, path="curved", preview=V4_PREVIEW)
    for spec in (f"v8={source}", f"v8npz={npz}"):
        name, make, seen = controller_from_spec(spec, path="curved")
        assert seen == {"preview": V4_PREVIEW}  # the plain env: the controller adds the base
        assert isinstance(make(), ResidualController)
        assert evaluate(make(), 2, path="curved", **seen) == classical
    assert main(["robot", "eval", "--controller", "dsac", str(npz), "--scenarios", "2",
                 "--path", "curved", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["success_rate"] == classical["success_rate"]
    assert out["accel_rate_m_s3"] == pytest.approx(classical["accel_rate_m_s3"], abs=1e-12)
    # a policy that is not zero: its correction is bounded by half of each bound around the base
    other = NumpyPolicy.load(export_npz(__import__("dsact.policy.export", fromlist=["load_any"])
                                        .load_any(_v8_policy_file(tmp_path, zero_mean=False)),
                                        tmp_path / "v8b.npz"))
    ctl, shadow = ResidualController(other, 0.5, P), PurePursuit()
    r = run_scenario(ctl, 10_000, path="straight", preview=V4_PREVIEW)
    env = MobileRobotEnv(path="straight", preview=V4_PREVIEW)
    env.reset(seed=10_000)
    shadow.reset()
    for command in r["actions"][:50]:
        base = shadow(None, env).astype(np.float64)
        assert np.all(np.abs(command - base) <= 0.5 * np.array([P.a_max, P.alpha_max]) + 1e-12)
        env.step(command)
    assert np.max(np.abs(r["actions"][:50] - run_scenario(
        PurePursuit(), 10_000, path="straight", preview=V4_PREVIEW)["actions"][:50])) > 1e-3
    # on the plain env it is, command for command, the residual env driven by the policy (to
    # float32 rounding: a drive passes each command on as float32)
    from dsact.experiments.robot import policy_controller
    for path in ("curved", "heldout"):
        direct = run_scenario(policy_controller(other), 10_001, path=path, preview=V4_PREVIEW,
                              residual=0.5)
        deployed = run_scenario(ResidualController(other, 0.5, P), 10_001, path=path,
                                preview=V4_PREVIEW)
        assert direct["actions"].shape == deployed["actions"].shape
        np.testing.assert_allclose(deployed["actions"], direct["actions"], rtol=0, atol=1e-6)
        assert direct["success"] == deployed["success"]
    # a correction beyond its bound (any act callable may return one) is clipped to it
    wild = ResidualController(lambda obs: np.array([5.0, -9.0]), 0.5, P)
    env = MobileRobotEnv(path="straight", preview=V4_PREVIEW)
    obs, _ = env.reset(seed=10_000)
    wild.reset()
    base = PurePursuit()
    base.reset()
    for _ in range(20):
        want = np.clip(base(None, env).astype(np.float64) + [0.5 * P.a_max, -0.5 * P.alpha_max],
                       [-P.a_max, -P.alpha_max], [P.a_max, P.alpha_max])
        command = wild(obs, env)
        assert np.array_equal(command, want)
        obs, *_ = env.step(command)
    # the real-time drive and the latency table time the whole cycle, classical included
    res = run_realtime(source, hz=50.0, seconds=0.3)
    assert res["cycles"] == 15 and res["outcome"] == "stopped"
    # the classical command moves the robot: 0.84 m/s^2 from rest, about 4 cm in 0.3 s
    assert 0.02 < res["progress_m"] < 0.06
    lat = residual_cycle_latency(source, calls=300)
    assert lat["residual"] == 0.5
    assert 0 < lat["classical_median_ms"] < lat["residual_cycle_median_ms"]
    assert main(["deploy", "bench", str(source), "--calls", "1000"]) == 0
    assert "classical command + numpy correction" in capsys.readouterr().out
    assert residual_cycle_latency(_robot_policy_file(tmp_path), calls=10) == {}
