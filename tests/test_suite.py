"""The experiment suite: task registry, wrappers, metrics, the sweep runner, reports."""

import csv
import importlib.util
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from conftest import progress_rows
from dsact.envs import make_env
from dsact.config import TASK_PRESETS
from dsact.envs.tasks import TASKS, PaperCarRacingActions, ScaleReward
from dsact.evaluate import (TAIL_TOLERANCE, BiasEstimator, rollout_length, soft_returns,
                            value_bias)
from dsact.experiments import metrics
from dsact.experiments.report import write_report
from dsact.experiments.suite import plan, run_status, run_sweep


def test_every_task_constructs_with_its_declared_shapes():
    from dsact.envs.tasks import DISCRETE_TASKS
    for task in TASKS.values():
        if task.name.startswith("MinAtar") and importlib.util.find_spec("minatar") is None:
            continue  # an optional extra (make test installs it)
        env = make_env(task.env_id)
        assert env.observation_space.shape == task.obs_shape, task.name
        if task.name in DISCRETE_TASKS:  # act_dim: the number of actions
            assert env.action_space.n == task.act_dim, task.name
        else:
            assert env.action_space.shape == (task.act_dim,), task.name
        env.close()
    assert TASK_PRESETS["Hopper"] == {"gamma": 0.999}


def test_car_racing_wrapper_maps_steer_and_gas_brake():
    class Recorder(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (4,), np.uint8)
        action_space = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.ones(3, np.float32))

        def step(self, action):
            self.last = action
            return np.zeros(4, np.uint8), 0.0, False, False, {}

        def reset(self, *, seed=None, options=None):
            return np.zeros(4, np.uint8), {}

    env = PaperCarRacingActions(Recorder())
    assert env.action_space.shape == (2,)
    for a, expected in (([0.3, 0.8], [0.3, 0.8, 0.0]), ([-1.0, -0.5], [-1.0, 0.0, 0.5]),
                        ([2.0, 0.0], [1.0, 0.0, 0.0])):
        env.step(np.array(a, np.float32))
        np.testing.assert_allclose(env.unwrapped.last, expected)


def test_reward_scale_wrapper_scales_once_and_keeps_the_unscaled_reward():
    env = ScaleReward(gym.make("Pendulum-v1"), 0.1)
    ref = gym.make("Pendulum-v1")
    env.reset(seed=3)
    ref.reset(seed=3)
    a = np.array([0.5], np.float32)
    _, r, *_, info = env.step(a)
    _, r_ref, *_ = ref.step(a)
    assert r == pytest.approx(0.1 * r_ref) and info["unscaled_reward"] == pytest.approx(r_ref)


def test_trainer_stores_scaled_rewards_and_logs_unscaled_returns(tmp_path, tiny_hparams):
    from dsact.config import build_config
    from dsact.training import Trainer
    runs = {}
    for scale in (1.0, 10.0):
        cfg = build_config(env_id="dsact-test/Point-v0", iterations=5, seed=2, reward_scale=scale,
                           checkpoint_every=0, **{**tiny_hparams, "eval_every": 5})
        t = Trainer(cfg, tmp_path / f"s{scale}")
        data = t.sampler.collect(100, t._random_policy)  # 100 steps: 2 episodes of 40
        runs[scale] = ({"data/reward": data["reward"]}, t.sampler.pop_episode_returns())
        t.close()
    b1, b10 = runs[1.0][0]["data/reward"], runs[10.0][0]["data/reward"]
    assert len(b1) == len(b10) > 0
    np.testing.assert_allclose(b10, 10.0 * b1, rtol=1e-6)  # stored: scaled exactly once
    returns1, returns10 = runs[1.0][1], runs[10.0][1]
    assert len(returns1) > 0 and returns10 == pytest.approx(returns1)  # logged: the env's own


# --- metrics -------------------------------------------------------------------------------

def test_average_final_return_is_the_max_in_the_last_ten_percent():
    progress = {"iteration": [100, 200, 850, 900, 950, 1000],
                "eval_return_mean": [50.0, 99.0, 70.0, 10.0, 30.0, 20.0]}
    # final 10% of 1000 iterations: rows with iteration > 900 -> 950, 1000
    assert metrics.average_final_return(progress, 1000) == 30.0
    # with a 1,100-iteration budget the window (> 990) holds only the row at 1000
    assert metrics.average_final_return(progress, 1100) == 20.0
    # a budget whose final 10% no row reached has no final return (NaN, not a number)
    assert np.isnan(metrics.average_final_return(progress, 10_000))


def test_soft_returns_and_value_bias_on_a_known_mdp():
    g, alpha, c = 0.9, 0.2, -0.5  # reward 1 every step, log pi = c every step
    n = 30
    true = soft_returns(np.ones(n), np.full(n, c), alpha, g)
    for t in (0, 10, n - 1):
        m = n - t
        ref = sum(g**k for k in range(m)) + sum(g**k * (-alpha * c) for k in range(1, m))
        assert true[t] == pytest.approx(ref, rel=1e-12)
    short = soft_returns(np.ones(10), np.full(10, c), alpha, g)  # a 10-step episode
    q = [true + 0.25, short - 1.0]
    b = value_bias(q, [np.ones(n), np.ones(10)], [np.full(n, c), np.full(10, c)], alpha, g, first=5)
    assert b == pytest.approx((0.25 - 1.0) / 2)


class _Countdown(gym.Env):
    """Deterministic: obs = [t], reward 1, 40 steps."""
    observation_space = gym.spaces.Box(0, 100, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t], np.float32), 1.0, False, self.t >= 40, {}


def test_bias_estimator_returns_the_known_bias():
    g, alpha, c, n = 0.95, 0.3, -0.7, 40
    true = soft_returns(np.ones(n), np.full(n, c), alpha, g)
    offset = 1.5

    def probe(state, obs, key, counter):  # a critic that overestimates by exactly `offset`
        t = obs[:, 0].astype(int)
        return (np.zeros((len(obs), 1), np.float32), np.full(len(obs), c),
                true[t] + offset, np.float32(alpha))

    est = BiasEstimator([_Countdown for _ in range(3)], 5, 0, "countdown", 1.0, g, first=200,
                        tail="truncated")
    assert est.run(probe, None, None) == {"value_bias": pytest.approx(offset, abs=1e-5)}
    est2 = BiasEstimator([_Countdown], 2, 0, "countdown", 2.0, g, tail="truncated")  # scale 2
    assert est2.run(probe, None, None)["value_bias"] == pytest.approx(
        np.mean(true + offset - soft_returns(2 * np.ones(n), np.full(n, c), alpha, g)), abs=1e-5)


class _Endless(_Countdown):
    """Reward 1 every step, never terminates; its time limit truncates at 40 and it goes on."""
    observation_space = gym.spaces.Box(0, 10_000, (1,), np.float32)


def test_the_rollout_estimate_completes_what_the_time_limit_cuts():
    g, alpha, c, first, limit = 0.95, 0.3, -0.7, 10, 50
    # the soft value of the endless episode, the same for every state: what a critic that
    # bootstraps through the truncation learns, exactly
    q_true = 1 / (1 - g) + g / (1 - g) * (-alpha * c)

    def probe(state, obs, key, counter):
        return (np.zeros((len(obs), 1), np.float32), np.full(len(obs), c),
                np.full(len(obs), q_true), np.float32(alpha))

    rollout = BiasEstimator([_Endless] * 2, 2, 0, "endless", 1.0, g, max_steps=limit,
                            first=first, tail="rollout")
    steps = rollout.steps
    assert steps == rollout_length(g, first, limit)
    assert steps == first + math.ceil(math.log(1e-3) / math.log(g))
    out = rollout.run(probe, None, None)
    # the truncated estimator charges the missing rest to the critic as overestimation ...
    cut = soft_returns(np.ones(40), np.full(40, c), alpha, g)[:first]
    assert out["value_bias_truncated"] == pytest.approx(np.mean(q_true - cut), rel=1e-6)
    assert out["value_bias_truncated"] > 0.5
    alone = BiasEstimator([_Endless] * 2, 2, 0, "endless", 1.0, g, max_steps=limit, first=first,
                          tail="truncated").run(probe, None, None)
    assert alone == {"value_bias": out["value_bias_truncated"]}  # the same episodes
    # ... the rollout leaves out at most TAIL_TOLERANCE of the discounted weight
    full = soft_returns(np.ones(steps), np.full(steps, c), alpha, g)[:first]
    assert out["value_bias"] == pytest.approx(np.mean(q_true - full), rel=1e-4)
    assert 0 < out["value_bias"] <= TAIL_TOLERANCE * q_true


def test_rollout_length_covers_the_discount():
    assert rollout_length(0.99, 200, 1000) == 1000  # 0.99^800 is already below 0.1%
    assert rollout_length(0.999, 200, 1000) == 200 + 6905  # ceil(ln 1e-3 / ln 0.999) = 6905
    assert rollout_length(0.0, 200, 1000) == 1000
    with pytest.raises(ValueError, match="discount"):
        rollout_length(1.0, 200, 1000)
    with pytest.raises(ValueError, match="rollout"):
        BiasEstimator([_Endless], 1, 0, "endless", 1.0, 0.9, tail="complete")


def test_bias_is_logged_during_training(tmp_path, tiny_hparams):
    from dsact.config import build_config
    from dsact.training import Trainer
    cfg = build_config(env_id="dsact-test/Point-v0", iterations=20, seed=0, bias_every=10,
                       bias_episodes=2, checkpoint_every=0, **tiny_hparams)
    t = Trainer(cfg, tmp_path / "run")
    t.run(20)
    t.close()
    rows = list(csv.DictReader(open(tmp_path / "run" / "progress.csv")))
    assert all(np.isfinite(float(r["value_bias"])) for r in rows)
    # the rollout estimate (the default) and the authors' truncated one, side by side
    assert cfg.run.bias_tail == "rollout"
    assert all(np.isfinite(float(r["value_bias_truncated"])) for r in rows)


def test_confidence_band_uses_student_t():
    curves = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]])
    mean, half = metrics.confidence_band(curves)
    np.testing.assert_allclose(mean, [3.0, 2.0])
    np.testing.assert_allclose(half, [4.303 * 2.0 / np.sqrt(3), 0.0])


# --- the runner and the report -------------------------------------------------------------

TINY = ["--hidden-sizes", "16", "16", "--warmup", "100", "--batch-size", "16",
        "--eval-episodes", "2", "--no-tensorboard"]


def _plan(**kw):
    return plan("benchmark", tasks=["InvertedDoublePendulum", "Reacher"], algos=["dsac-t"],
                iterations=20, eval_every=10, extra_args=TINY, **kw)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    runs = _plan(seeds=[1, 2])
    counts = run_sweep(runs, out, jobs=2, log=lambda *a: None)
    return out, runs, counts


@pytest.mark.slow
def test_sweep_completes_then_a_rerun_does_no_work(sweep):
    out, runs, counts = sweep
    assert counts == {"skipped": 0, "resumed": 0, "started": 4, "failed": 0, "stopped": 0}
    assert all(run_status(out / "runs" / r.name, r.iterations) == "done" for r in runs)
    mtimes = {r.name: os.path.getmtime(out / "runs" / r.name / "progress.csv") for r in runs}
    again = run_sweep(runs, out, jobs=2, log=lambda *a: None)
    assert again == {"skipped": 4, "resumed": 0, "started": 0, "failed": 0, "stopped": 0}
    assert mtimes == {r.name: os.path.getmtime(out / "runs" / r.name / "progress.csv") for r in runs}


@pytest.mark.slow
def test_a_killed_sweep_completes_only_the_missing_runs(tmp_path):
    runs = _plan(seeds=[1, 2])
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "dsact", "suite", "run", "benchmark", "--tasks",
           "InvertedDoublePendulum", "Reacher", "--algos", "dsac-t", "--seeds", "1", "2",
           "--iterations", "20", "--eval-every", "10", "--jobs", "1", "--out", str(out),
           "--train-args", " ".join(TINY)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline:
        if any(run_status(out / "runs" / r.name, 20) == "done" for r in runs):
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the runner and its current run, as in a crash
    proc.wait()
    done_before = {r.name for r in runs if run_status(out / "runs" / r.name, 20) == "done"}
    assert 1 <= len(done_before) < 4
    mtimes = {n: os.path.getmtime(out / "runs" / n / "progress.csv") for n in done_before}
    counts = run_sweep(runs, out, jobs=1, log=lambda *a: None)
    assert counts["skipped"] == len(done_before) and counts["failed"] == 0
    assert counts["started"] + counts["resumed"] == 4 - len(done_before)
    assert all(run_status(out / "runs" / r.name, 20) == "done" for r in runs)
    assert mtimes == {n: os.path.getmtime(out / "runs" / n / "progress.csv") for n in done_before}
    for r in runs:  # no run counted twice: one row per evaluation, iterations 10 and 20
        rows = list(csv.DictReader(open(out / "runs" / r.name / "progress.csv")))
        assert [int(x["iteration"]) for x in rows] == [10, 20]


@pytest.mark.slow
def test_a_signal_stops_the_sweep_and_no_further_run_starts(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "dsact", "suite", "run", "benchmark", "--tasks",
           "InvertedDoublePendulum", "--algos", "dsac-t", "--seeds", "1", "2",
           "--iterations", "100000", "--eval-every", "10", "--jobs", "1", "--out", str(out),
           "--train-args", " ".join(TINY)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = out / "runs" / "InvertedDoublePendulum__dsac-t__s1"
    deadline = time.time() + 240
    # a first evaluation row: the run is in its training loop, where a signal checkpoints
    while time.time() < deadline and not ((first / "progress.csv").is_file()
                                          and len(progress_rows(first)) >= 1):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)  # the sweep only, as `kill PID` does
    output, _ = proc.communicate(timeout=240)
    assert proc.returncode == 130, output
    assert run_status(first, 100000) == "resumable"  # it checkpointed on the way out
    assert not (out / "runs" / "InvertedDoublePendulum__dsac-t__s2").exists()  # never started
    assert "'stopped': 2" in output and "rerun the same command" in output


@pytest.mark.slow  # it reads the sweep fixture's four real runs
def test_report_writes_tables_in_the_papers_layout_and_the_figures(sweep):
    out, runs, _ = sweep
    paths = write_report(out)
    rep = out / "report"
    lines = (rep / "table_return.md").read_text().splitlines()
    header = [c.strip() for c in lines[2].strip("|").split("|")]
    assert header == ["Task", "dsac-t", "paper DSAC-T", "paper SAC"]
    body = {row.strip("|").split("|")[0].strip(): [c.strip() for c in row.strip("|").split("|")[1:]]
            for row in lines[4:]}
    assert set(body) == {"InvertedDoublePendulum", "Reacher"}
    for task, cells in body.items():
        recs = [metrics.load_run(out / "runs" / r.name) for r in runs if r.task == task]
        vals = [metrics.average_final_return(x.progress, x.iterations) for x in recs]
        mean, std = float(np.mean(vals)), float(np.std(vals))
        assert cells[0] == f"**{mean:.1f} ± {std:.1f}**"  # the only algo is the best: bold
        assert float(cells[1]) == TASKS[task].paper_dsac_t
    tex = (rep / "table_return.tex").read_text()
    assert r"\begin{tabular}" in tex and r"\textbf{" in tex and "InvertedDoublePendulum" in tex
    for name in ("curves_InvertedDoublePendulum.png", "curves_Reacher.png", "curves_grid.png"):
        assert (rep / name).stat().st_size > 1000 and rep / name in paths
    assert "2 seed(s)" in lines[0]


def test_the_reward_scale_ablation_keeps_the_papers_fixed_initial_alpha():
    runs = plan("ablation-reward-scale", seeds=[1], iterations=100)
    assert sorted({r.reward_scale for r in runs}) == [0.01, 0.1, 1.0, 10.0]
    fixed = ["--init-alpha-scaling", "fixed"]
    assert all(r.extra[-2:] == fixed for r in runs)
    assert not any("--init-alpha-scaling" in r.extra for r in _plan(seeds=[1]))


# --- the MuJoCo 100k table ------------------------------------------------------------------

def test_the_return_at_env_steps_is_interpolated_between_evaluations():
    progress = {"env_steps": [5256.0, 10256.0, 15256.0], "eval_return_mean": [100.0, 300.0, 200.0]}
    assert metrics.return_at_env_steps(progress, 10256) == 300.0
    assert metrics.return_at_env_steps(progress, 7756) == pytest.approx(200.0)  # half-way
    assert metrics.return_at_env_steps(progress, 15000) == pytest.approx(200.0 + 100.0 * 256 / 5000)
    assert math.isnan(metrics.return_at_env_steps(progress, 20000))  # past the last evaluation
    assert math.isnan(metrics.return_at_env_steps(progress, 5000))


def test_the_mujoco_100k_sweep_is_the_published_protocol_and_every_run_builds():
    from dsact.cli import build_parser
    from dsact.cli.train import settings
    from dsact.config import build_config

    runs = plan("mujoco-100k")
    assert len(runs) == 25 and {r.seed for r in runs} == {1, 2, 3, 4, 5}
    assert {r.env_id for r in runs} == {"HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4",
                                        "Humanoid-v4"}  # Ant as published: no contact forces
    for r in runs[::5]:
        args = build_parser().parse_args(r.command(Path("runs"))[3:])
        cfg = build_config(**settings(args))
        assert (cfg.run.iterations, cfg.run.eval_every, cfg.run.eval_episodes) == (100_000, 5_000, 10)
        assert cfg.run.protocol == "fast" and cfg.run.samples_per_iteration == 1
    assert gym.make("Ant-v4").observation_space.shape == (27,)


def test_env_steps_table_reads_each_seed_at_the_marks(tmp_path):
    from dsact.experiments.report import _env_steps_table

    def rec(seed, scale):
        steps = [5256.0 + 5000 * k for k in range(20)]  # to 100,256
        ret = [scale * s / 1000 for s in steps]
        return metrics.RunRecord(tmp_path, "Hopper-v4", "dsac-t", seed, 1.0, 100_000,
                                 {"env_steps": steps, "eval_return_mean": ret,
                                  "wall_s": [60.0 * (k + 1) for k in range(20)]})

    table = _env_steps_table({("Hopper", "dsac-t", 1.0): [rec(1, 1.0), rec(2, 3.0)]},
                             ["Hopper"], ["dsac-t"], ["AMD EPYC 7B13, 2 cores"])
    row = [line for line in table.splitlines() if line.startswith("| Hopper")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    # 25k: 25 and 75 (mean 50); 50k: 50 and 150; 100k: 100 and 300; wall 20 min each
    assert cells == ["Hopper", "dsac-t", "2", "50 [25, 75]", "100 [50, 150]", "200 [100, 300]", "20 [20, 20]"]
    assert "AMD EPYC 7B13, 2 cores" in table


def test_parallel_sweep_jobs_each_get_a_core_and_one_xla_thread():
    from dsact.experiments.suite import ONE_THREAD_XLA, _pinned, core_slots

    assert core_slots(1) is None
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("one core: nothing to pin")
    slots = core_slots(2)
    got = {slots.get_nowait(), slots.get_nowait()}
    assert got == set(cores[:2]) and slots.empty()
    env, pin = _pinned(cores[1])
    assert ONE_THREAD_XLA in env["XLA_FLAGS"]
    out = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                         env=env, preexec_fn=pin, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str([cores[1]])


def test_a_sweep_plans_seed_major_so_a_short_sweep_has_every_task_at_its_first_seeds():
    runs = plan("benchmark", tasks=["Reacher", "Hopper"], algos=["sac", "dsac-t"],
                seeds=[3, 1, 2], iterations=20, eval_every=10)
    first = runs[:4]  # cut after one seed: every task and algorithm has run once
    assert {(r.task, r.algo) for r in first} == {(t, a) for t in ("Reacher", "Hopper")
                                                for a in ("sac", "dsac-t")}
    assert [r.seed for r in runs] == [3] * 4 + [1] * 4 + [2] * 4


@pytest.mark.parametrize("name", sorted(__import__("dsact.cli.suite", fromlist=["x"]).SWEEP_OWNS))
def test_every_flag_the_sweep_owns_is_refused_in_train_args(name, tmp_path, capsys):
    from dsact.cli import main
    from dsact.cli.train import standalone_parser

    action = next(a for a in standalone_parser()._actions if a.dest == name)
    flag = action.option_strings[0]
    value = [] if action.nargs == 0 else ["HalfCheetah-v5" if name == "env_id" else
                                          "sac" if name == "algo" else
                                          str(tmp_path) if name in ("out", "resume", "init_from")
                                          else "x" if name == "run_name" else "7"]
    code = main(["suite", "run", "benchmark", "--tasks", "Reacher", "--algos", "sac", "--seeds",
                 "1", "--out", str(tmp_path / "s"), "--dry-run",
                 f"--train-args={' '.join([flag, *value])}"])
    err = capsys.readouterr().err
    assert code == 2 and "which the sweep sets" in err, (flag, err)
    assert not (tmp_path / "s").exists()
