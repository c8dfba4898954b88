"""benchmarks/peers.py: the multi-seed summary's figures, merges and flags on made-up rows, a
real (tiny) run that writes the CSV, the figure and the table, and a tiny run of each peer
kind (SB3 and SBX; skipped where the bench extra is not installed)."""

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import dsact

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("peers")


@pytest.fixture(scope="module")
def vs():
    return MODULE


def _curve(run, seed, returns, walls, every=100, std=0.0):
    return [{"run": run, "seed": seed, "env_steps": every * (i + 1), "train_wall_s": w,
             "eval_return_mean": r, "eval_return_std": std}
            for i, (r, w) in enumerate(zip(returns, walls))]


def _rows(vs):
    rows = []
    for seed in (1, 2):
        rows.append({"run": vs.RANDOM, "seed": seed, "env_steps": 0, "train_wall_s": 0.0,
                     "eval_return_mean": -100.0, "eval_return_std": 0.0})
        rows += _curve(vs.SB3, seed, [-50, 0, 50], [1, 2, 3])
        rows += _curve("dsact-sample-efficient", seed, [0, 50, 100 + 10 * seed], [2, 4, 6])
    return rows


def test_area_threshold_and_ahead_counts(vs):
    runs = vs.by_run(_rows(vs))
    sb3 = runs[vs.SB3][1]
    assert vs.area_above(sb3, -100.0, 300) == 100 * 150 / 2 + 100 * 250 / 2
    assert vs.first_reaching(sb3, 0.0)["env_steps"] == 200
    assert vs.at_wall(sb3, 0.5) is None and vs.at_wall(sb3, 2.5) == 0
    assert vs.common_limits(runs) == (300, 2, 3)
    (a1, n1, g1, c1), (a2, n2, g2, c2) = vs.ahead_counts(runs, "dsact-sample-efficient", 300, 2, 3)
    assert (a1, n1, g1, c1) == (3, 3, 50.0, 0)
    # on [2 s, 3 s] both sit at 0 until SB3's third evaluation (50) lands at 3 s: with
    # noiseless evaluations that gap is beyond noise
    assert (a2, n2, g2, c2) == (39, 40, -50.0, 1)
    # episodes spread by 200: the standard error of each mean over 2 seeds is
    # 200 / sqrt(10 * 2) = 44.7, of the difference 63.2, so -50 is within 2 s.e.
    noisy = vs.by_run([dict(r, eval_return_std=200.0) for r in _rows(vs)])
    assert vs.ahead_counts(noisy, "dsact-sample-efficient", 300, 2, 3)[1][3] == 0
    assert vs.mean_range([1.0, 3.0], "{:.2f}") == "2.00 [1.00, 3.00]" and vs.mean_range([]) == "--"
    assert vs.mean_range([2.0, float("nan")]) == "2.0"  # non-finite values dropped


def _table_row(lines, i):
    """Row ``i`` of a Markdown table (``lines[0]`` its header) as {column: cell}."""
    cells = lambda line: [c.strip() for c in line.strip("|").split("|")]  # noqa: E731
    return dict(zip(cells(lines[0]), cells(lines[i])))


def test_summary_table(vs):
    lines = vs.summarise(_rows(vs), target=0.0)
    row = _table_row(lines, 2)
    assert row["run"] == "dsact-sample-efficient" and row["seeds"] == "2"
    assert row["return at 300 env steps"] == "115.0 [110.0, 120.0]"
    assert row["env steps to 0"] == "100 [100, 100]"
    assert row["sb3-sac's env steps to 0 / run's"] == "2.00 [2.00, 2.00]"
    assert row["sb3-sac's seconds to 0 / run's"] == "1.00 [1.00, 1.00]"
    # areas above -100 up to 300 steps: dsact 12500 + (150 + 210|220) * 50, SB3 20000
    assert row["area above random vs sb3-sac"] == "1.54 [1.52, 1.55]"
    assert row["at or above sb3-sac (env steps)"] == "3/3 (worst +50.0; 0 beyond noise)"
    assert row["stolen"] == "--" and row["package"] == "--"  # rows without them
    sb3 = _table_row(lines, 3)
    assert sb3["run"] == vs.SB3 and sb3["area above random vs sb3-sac"] == "--"
    assert lines[-1] == "Random policy (same start states): -100.0 [-100.0, -100.0]."


def test_no_area_ratio_where_sb3_is_not_above_random(vs):
    # SB3 below the random policy's return on seed 2: a ratio of areas would change sign
    rows = [r if not (r["run"] == vs.SB3 and r["seed"] == 2)
            else dict(r, eval_return_mean=r["eval_return_mean"] - 200.0) for r in _rows(vs)]
    row = _table_row(vs.summarise(rows, target=None), 2)
    assert row["area above random vs sb3-sac"] == "-- (sb3-sac not above random on 1/2 seeds)"


def test_old_single_seed_csv_reads_as_seed_1(vs, tmp_path):
    path = tmp_path / "old.csv"
    path.write_text("run,env_steps,train_wall_s,eval_return_mean,eval_return_std\n"
                    "sb3-sac,2000,10.5,-900.0,12.0\n")
    (row,) = vs.read_rows(path)
    assert math.isnan(row.pop("steal_fraction"))
    assert row == {"run": "sb3-sac", "seed": 1, "env_steps": 2000, "train_wall_s": 10.5,
                   "eval_return_mean": -900.0, "eval_return_std": 12.0, "package": ""}


def test_any_run_can_be_the_reference_and_versus_compares_each_preset_with_each_peer(vs):
    rows = _rows(vs) + [dict(r, run="sbx-sac", eval_return_mean=r["eval_return_mean"] + 60)
                        for r in _rows(vs) if r["run"] == vs.SB3]
    lines = vs.summarise(rows, target=0.0, reference="sbx-sac")
    row = _table_row(lines, 2)
    assert row["run"] == "dsact-sample-efficient"
    # sbx-sac's curve is SB3's + 60: [10, 60, 110] against dsact's [0, 50, 110|120]
    assert row["at or above sbx-sac (env steps)"] == "1/3 (worst -10.0; 2 beyond noise)"
    table = vs.versus(rows)
    assert table[0].startswith("| dsact preset | peer |")
    cells = {(r["dsact preset"], r["peer"]): r for r in (_table_row(table, i) for i in (2, 3))}
    assert cells["dsact-sample-efficient", "sb3-sac"]["at or above (env steps)"].startswith("3/3")
    assert cells["dsact-sample-efficient", "sbx-sac"]["at or above (env steps)"].startswith("1/3")
    assert vs.versus([r for r in rows if r["run"] != "dsact-sample-efficient"]) == []


def test_a_run_the_hypervisor_slowed_is_flagged(vs):
    rows = [dict(r, steal_fraction=0.08 if r["seed"] == 2 else 0.01, package="sbx-rl 0.28.0")
            if r["run"] == vs.SB3 else r for r in _rows(vs)]
    sb3 = _table_row(vs.summarise(rows, target=None), 3)
    assert sb3["stolen"] == "8% !" and sb3["package"] == "sbx-rl 0.28.0"
    calm = [dict(r, steal_fraction=0.01) for r in rows]
    assert _table_row(vs.summarise(calm, target=None), 3)["stolen"] == "1%"


def test_merged_files_join_and_the_newer_run_replaces_the_older(vs, tmp_path):
    old = _curve(vs.SB3, 1, [1, 2], [1, 2]) + _curve("sbx-tqc", 1, [5], [1])
    new = _curve(vs.SB3, 1, [7, 8, 9], [1, 2, 3])
    merged = vs.merge_rows(new, [old])
    assert [r["eval_return_mean"] for r in merged if r["run"] == vs.SB3] == [7, 8, 9]
    assert [r["eval_return_mean"] for r in merged if r["run"] == "sbx-tqc"] == [5]
    # and through the CSV: NaN steal fractions are written empty and read back as NaN
    vs.write_outputs([dict(r, steal_fraction=math.nan) for r in merged], tmp_path / "peers_X",
                     "X", 1.0, None)
    back = vs.read_rows(tmp_path / "peers_X.csv")
    assert len(back) == 4 and all(math.isnan(r["steal_fraction"]) for r in back)


@pytest.mark.slow
def test_a_real_run_writes_csv_figure_and_table(tmp_path):
    cmd = [sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--minutes", "0.3",
           "--eval-every-steps", "100", "--seeds", "1", "--runs", "dsact-sample-efficient",
           "--out", str(tmp_path), "--runs-dir", str(tmp_path / "runs"), "--set", "warmup=300",
           "batch_size=64", "hidden_sizes=[32,32]", "--cold-compile"]
    env = {k: v for k, v in os.environ.items()
           if k not in ("DSACT_COMPILATION_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600,
                   env={**env, "XDG_CACHE_HOME": str(tmp_path / "xdg")})
    assert not (tmp_path / "xdg" / "dsact").exists()  # --cold-compile: no compilation cache
    stem = tmp_path / "peers_Pendulum-v1"
    with open(f"{stem}.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["run"] for r in rows[:1]] == ["random-policy"]
    mine = [r for r in rows if r["run"] == "dsact-sample-efficient"]
    steps = [int(r["env_steps"]) for r in mine]
    # the warm-up's evaluation points (the initial policy), then every 100 steps after it
    assert steps[:4] == [100, 200, 300, 400] and steps == list(range(100, 100 * len(steps) + 1, 100))
    walls = [float(r["train_wall_s"]) for r in mine]
    assert walls == sorted(walls) and walls[-1] >= 0.3 * 60 * 0.9
    assert Path(f"{stem}.png").stat().st_size > 10_000
    assert (tmp_path / "runs" / "peers_Pendulum-v1" / "sample-efficient-s1" / "config.json").exists()
    assert {r["package"] for r in mine} == {f"dsact {dsact.__version__}"}
    assert all(0 <= float(r["steal_fraction"]) < 1 for r in mine)
    table = Path(f"{stem}.md").read_text()
    assert table.startswith("| run | seeds |") and "| dsact-sample-efficient | 1 |" in table
    # --summarise-only rebuilds the same table from the CSV
    subprocess.run([sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--summarise-only",
                    "--out", str(tmp_path)], check=True, capture_output=True, timeout=300)
    assert Path(f"{stem}.md").read_text() == table


@pytest.mark.slow
@pytest.mark.parametrize("run", list(MODULE.PEERS))
def test_each_peer_kind_runs_a_few_hundred_steps(run, tmp_path):
    package = {"stable-baselines3": "stable_baselines3", "sbx-rl": "sbx",
               "sb3-contrib": "sb3_contrib"}[MODULE.PEERS[run][0]]
    pytest.importorskip(package)
    env = "CartPole-v1" if run in MODULE.ZOO else "Pendulum-v1"  # the DQNs take discrete actions
    # past each peer's learning start (100 for SB3's and SBX's defaults, 1,000 for the Zoo's
    # QR-DQN on CartPole, whose first 128 gradient steps come at 1,024), so its update runs
    steps = 1100 if run == "sb3-qrdqn" else 400
    p = subprocess.run([sys.executable, str(SCRIPT), "--one", run, "--env", env,
                        "--minutes", "10", "--env-steps", str(steps), "--eval-every-steps", "100",
                        "--seed", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.loads(p.stdout.splitlines()[-1].removeprefix("ROWS "))
    assert [r["env_steps"] for r in rows] == list(range(100, steps + 1, 100))  # every 100 steps
    walls = [r["train_wall_s"] for r in rows]
    assert walls == sorted(walls) and all(math.isfinite(r["eval_return_mean"]) for r in rows)
    if run in MODULE.ZOO:  # the RL Zoo's settings for the task, its schedules over its budget
        import gymnasium as gym
        model = MODULE.peer_model(run, gym.make(env), 1, env)
        assert model.learning_rate == MODULE.ZOO[run][env]["learning_rate"]
        assert model.exploration_fraction == MODULE.ZOO[run][env]["exploration_fraction"]
        assert MODULE.zoo_settings(run, env)[1] == MODULE.ZOO[run][env]["n_timesteps"]
    if run == "sbx-crossq-256":  # the [256, 256] critic, not SBX's default [1024, 1024]
        import gymnasium as gym
        model = MODULE.peer_model(run, gym.make("Pendulum-v1"), 1)
        assert model.policy.net_arch_qf == [256, 256]


def test_a_run_without_an_evaluation_is_listed_not_dropped(vs, tmp_path):
    rows = _rows(vs) + [{"run": "sbx-crossq", "seed": s, "env_steps": steps, "train_wall_s": 90.0,
                         "eval_return_mean": math.nan, "eval_return_std": math.nan}
                        for s, steps in ((1, 700), (2, 900))]
    lines = vs.summarise(rows, target=0.0)
    assert lines[-1] == ("No evaluation within the budget (the first evaluation point was not"
                         " reached): sbx-crossq (seeds 1, 2: 800 [700, 900] env steps done).")
    assert _table_row(lines, 2)["return at 300 env steps"] == "115.0 [110.0, 120.0]"  # unchanged
    assert all("sbx-crossq" not in line for line in vs.versus(rows))
    vs.write_outputs(rows, tmp_path / "peers_X", "X", 1.0, 0.0)  # through the CSV and back
    back = vs.read_rows(tmp_path / "peers_X.csv")
    assert vs.split_unevaluated(back)[1] == {"sbx-crossq": {1: 700, 2: 900}}


def test_a_task_of_the_suite_names_its_env_and_a_namespaced_id_makes_a_file_name(vs):
    from dsact.envs.tasks import TASKS
    assert vs.env_id_of("Ant") == TASKS["Ant"].env_id == "dsact/Ant-v4-contact"
    assert vs.env_id_of("HalfCheetah-v5") == "HalfCheetah-v5"
    assert vs.file_name(vs.env_id_of("Ant")) == "Ant-v4-contact"
    assert vs.file_name("Pendulum-v1") == "Pendulum-v1"


def test_a_labelled_variant_is_compared_as_a_dsact_run_and_a_bad_label_is_refused(vs):
    variant = "dsact-sample-efficient+relu256"
    rows = [dict(r, run=variant) if r["run"] == "dsact-sample-efficient" else r
            for r in _rows(vs)]
    table = vs.versus(rows)
    assert _table_row(table, 2)["dsact preset"] == variant
    assert vs.package_version(variant).startswith("dsact ")
    for runs, label in ((["dsact-sample-efficient", "dsact-paper"], variant),
                        (["dsact-paper"], variant), (["dsact-sample-efficient"], "relu256")):
        p = subprocess.run([sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--runs", *runs,
                            "--label", label, "--summarise-only"], capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2 and "--label needs exactly one dsact run" in p.stderr


def test_a_short_peer_limits_only_its_own_pairs_in_the_versus_table(vs):
    rows = _rows(vs) + _curve("sbx-crossq", 1, [-90], [1]) + _curve("sbx-crossq", 2, [-90], [1])
    cells = {r["peer"]: r for r in (_table_row(vs.versus(rows), i) for i in (2, 3))}
    assert cells["sb3-sac"]["at or above (env steps)"].startswith("3/3")  # all three points
    assert cells["sbx-crossq"]["at or above (env steps)"].startswith("1/1")  # its one point


def test_summarise_only_with_runs_shows_those_runs_of_a_merged_csv(vs, tmp_path):
    vs.write_outputs(_rows(vs), tmp_path / "peers_Pendulum-v1", "Pendulum-v1", 1.0, 0.0)
    subprocess.run([sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--summarise-only",
                    "--fresh", "--merge", str(tmp_path / "peers_Pendulum-v1.csv"), "--runs",
                    vs.SB3, "--out", str(tmp_path / "only")], check=True, capture_output=True,
                   timeout=300)
    back = vs.read_rows(tmp_path / "only" / "peers_Pendulum-v1.csv")
    assert {r["run"] for r in back} == {vs.RANDOM, vs.SB3}
    assert "dsact-sample-efficient" not in (tmp_path / "only" / "peers_Pendulum-v1.md").read_text()


@pytest.mark.slow
def test_env_steps_stop_a_run_at_a_fixed_budget_before_its_minutes(tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), "--one", "dsact-fast", "--env", "Pendulum-v1",
                        "--minutes", "30", "--env-steps", "600", "--eval-every-steps", "100",
                        "--seed", "1", "--out", str(tmp_path), "--runs-dir", str(tmp_path / "runs"),
                        "--set", "hidden_sizes=[32,32]"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.loads(p.stdout.splitlines()[-1].removeprefix("ROWS "))
    assert [r["env_steps"] for r in rows] == [100, 200, 300, 400, 500, 600]


def test_the_zoo_settings_hold_their_schedules_and_refuse_an_untuned_task():
    kwargs, budget = MODULE.zoo_settings("sb3-qrdqn", "LunarLander-v3")
    assert budget == 100_000 and "n_timesteps" not in kwargs
    lr = kwargs["learning_rate"]  # the zoo's lin_1.5e-3: 1.5e-3 times the progress remaining
    assert lr(1.0) == pytest.approx(1.5e-3) and lr(0.5) == pytest.approx(7.5e-4)
    assert MODULE.zoo_settings("sbx-sac", "Pendulum-v1") == ({}, None)
    with pytest.raises(SystemExit, match="sb3-dqn has RL Zoo settings for CartPole-v1"):
        MODULE.zoo_settings("sb3-dqn", "Pendulum-v1")


def test_the_random_policy_of_a_discrete_task_draws_action_indices():
    rows = MODULE.random_policy_rows("CartPole-v1", 1, 100)
    assert rows[0]["run"] == MODULE.RANDOM and 8 <= rows[0]["eval_return_mean"] <= 60


def test_the_minatar_peers_take_the_minatar_papers_network_and_settings():
    pytest.importorskip("sb3_contrib")
    pytest.importorskip("minatar")
    import gymnasium as gym
    import torch
    from dsact.envs.tasks import register_tasks
    register_tasks()
    env_id = "dsact/MinAtar-Breakout-v1"
    for run, quantiles in (("sb3-dqn", None), ("sb3-qrdqn", 200)):
        model = MODULE.peer_model(run, gym.make(env_id), 1, env_id)
        assert (model.batch_size, model.learning_starts, model.target_update_interval,
                model.buffer_size) == (32, 5000, 1000, 100_000)
        net = model.policy.q_net if run == "sb3-dqn" else model.policy.quantile_net
        conv = net.features_extractor.net[0]
        assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride) == (
            4, 16, (3, 3), (1, 1))
        assert net.features_extractor.features_dim == 8 * 8 * 16
        assert isinstance(model.policy.optimizer, torch.optim.RMSprop)
        if quantiles:
            assert model.policy.n_quantiles == quantiles
        # the image reaches the network channels first, scaled to [0, 1]
        obs, _ = gym.make(env_id).reset(seed=0)
        tensor = model.policy.obs_to_tensor(obs)[0]
        assert tuple(tensor.shape) == (1, 4, 10, 10)
