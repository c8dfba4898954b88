"""The paper's metrics and the report's tables against values computed by hand."""

import json
import math

import numpy as np
import pytest

from dsact.envs.tasks import TASKS
from dsact.experiments import metrics
from dsact.experiments.report import write_report
from dsact.runs.logger import BASE_COLUMNS


def test_final_bias_is_the_mean_over_the_final_window_skipping_unlogged_rows():
    progress = {"iteration": [100, 500, 910, 950, 1000],
                "value_bias": [9.0, 9.0, 1.0, math.nan, 4.0]}
    assert metrics.final_bias(progress, 1000) == pytest.approx(2.5)  # rows 910 and 1000
    assert math.isnan(metrics.final_bias({"iteration": [1000]}, 1000))  # never logged
    # a run with bias_tail truncated has no rollout figure
    assert math.isnan(metrics.final_bias(progress, 1000, "rollout"))


def test_final_bias_reads_each_estimator_from_a_rollout_run():
    progress = {"iteration": [950, 1000], "value_bias": [0.5, 1.5],
                "value_bias_truncated": [4.0, 6.0]}
    assert metrics.final_bias(progress, 1000) == pytest.approx(5.0)  # the authors' estimator
    assert metrics.final_bias(progress, 1000, "rollout") == pytest.approx(1.0)
    with pytest.raises(ValueError, match="estimator"):
        metrics.final_bias(progress, 1000, "complete")


def test_seconds_per_1000_iterations_excludes_evaluation_time():
    progress = {"iteration": [1000, 3000, 5000], "wall_s": [10.0, 40.0, 80.0],
                "eval_s": [0.0, 6.0, 20.0]}
    # training time 10 -> 60 s over 4000 iterations
    assert metrics.seconds_per_1000_iterations(progress) == pytest.approx(12.5)
    assert math.isnan(metrics.seconds_per_1000_iterations({"iteration": [5], "wall_s": [1.0]}))


def test_iqm_is_the_mean_of_the_middle_half():
    assert metrics.iqm([100.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]) == pytest.approx(4.5)
    assert metrics.iqm([1.0, 2.0, 3.0, 1000.0]) == pytest.approx(2.5)


def test_bootstrap_ci_of_the_mean_has_the_normal_width():
    v = np.random.default_rng(0).normal(size=400)
    lo, hi = metrics.bootstrap_ci(v, stat=np.mean, reps=4000)
    # 95% interval of a mean of 400 unit-variance draws: about +- 1.96 / sqrt(400)
    assert hi - lo == pytest.approx(2 * 1.96 * v.std() / 20, rel=0.08)
    assert lo < v.mean() < hi
    assert metrics.bootstrap_ci([3.0] * 10) == (3.0, 3.0)


def test_mean_std_skips_non_finite_values():
    assert metrics.mean_std([1.0, math.nan, 3.0]) == (2.0, 1.0, 2)
    m, s, n = metrics.mean_std([math.nan])
    assert math.isnan(m) and math.isnan(s) and n == 0


def test_aligned_curves_keep_only_the_iterations_every_run_logged():
    a = metrics.RunRecord(None, "e", "a", 1, 1.0, 30,
                          {"iteration": [10, 20, 30], "eval_return_mean": [1.0, 2.0, 3.0]})
    b = metrics.RunRecord(None, "e", "a", 2, 1.0, 30,
                          {"iteration": [10, 20], "eval_return_mean": [5.0, 6.0]})
    its, curves = metrics.aligned_curves([a, b])
    assert its.tolist() == [10, 20]
    np.testing.assert_array_equal(curves, [[1.0, 2.0], [5.0, 6.0]])


# --- the report's bias, cost and aggregate tables ------------------------------------------------

def _fake_run(root, name, env_id, algo, seed, returns, bias, wall, evals, truncated=None):
    run = root / "runs" / name
    run.mkdir(parents=True)
    (root / "sweep.json").write_text('{"experiment": "benchmark", "runs": []}\n')
    cfg = {"run": {"env_id": env_id, "algo": algo, "seed": seed, "reward_scale": 1.0,
                   "iterations": 1000}, "algo": {}}
    (run / "config.json").write_text(json.dumps(cfg))
    cols = BASE_COLUMNS + ["value_bias"] + (["value_bias_truncated"] if truncated else [])
    lines = [",".join(cols)]
    for it, r, b, w, e, bt in zip((500, 950, 1000), returns, bias, wall, evals,
                                  truncated or [None] * 3):
        row = {"iteration": it, "env_steps": 20 * it, "wall_s": w, "eval_s": e,
               "eval_return_mean": r, "eval_return_std": 0.0, "eval_return_min": r,
               "eval_return_max": r, "train_return_mean": r, "value_bias": b,
               "value_bias_truncated": bt}
        lines.append(",".join(str(row[c]) for c in cols))
    (run / "progress.csv").write_text("\n".join(lines) + "\n")


def _cells(path, row_name):
    for line in path.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells and cells[0] == row_name:
            return cells[1:]
    raise AssertionError(f"no row {row_name} in {path}")


def test_report_bias_cost_and_aggregate_tables(tmp_path):
    # two tasks with paper numbers, two seeds each; final window (> 900): rows 950 and 1000
    for task, base in (("Hopper", 3000.0), ("Walker2d", 5000.0)):
        env_id = TASKS[task].env_id
        for seed, shift in ((1, 0.0), (2, 100.0)):
            _fake_run(tmp_path, f"{task}_s{seed}", env_id, "dsac-t", seed,
                      returns=[base - 500, base + shift, base - 100], bias=[7.0, 1.0 + seed, 3.0],
                      wall=[50.0, 100.0, 110.0], evals=[0.0, 5.0, 5.0 + seed])
    write_report(tmp_path)
    rep = tmp_path / "report"
    # bias: mean of rows 950 and 1000 = (1 + seed + 3) / 2 -> 2.5 and 3.0; mean 2.75, std 0.25
    assert _cells(rep / "table_bias.md", "Hopper")[0] == "**2.75 ± 0.25**"
    assert float(_cells(rep / "table_bias.md", "Hopper")[1]) == TASKS["Hopper"].paper_bias
    # cost: training time from row 500 (50 s) to row 1000 (110 - eval) over 500 iterations
    # seed 1: (104 - 50) / 500 * 1000 = 108; seed 2: (103 - 50) / 500 * 1000 = 106
    assert _cells(rep / "table_cost.md", "Walker2d")[0] == "**107.00 ± 1.00**"  # the fastest: bold
    # aggregate: final returns (max in window) per task, normalised by the paper's DSAC-T
    h = np.mean([3000.0, 3100.0]) / abs(TASKS["Hopper"].paper_dsac_t)
    w = np.mean([5000.0, 5100.0]) / abs(TASKS["Walker2d"].paper_dsac_t)
    row = _cells(rep / "aggregate.md", "dsac-t")
    assert float(row[0]) == pytest.approx(metrics.iqm([h, w]), abs=1e-3)
    lo, hi = (float(x) for x in row[1].strip("[]").split(","))
    assert lo <= float(row[0]) <= hi and int(row[2]) == 2
    assert not (rep / "table_bias_rollout.md").exists()  # these runs logged the truncated one


def test_report_shows_both_value_bias_estimators_of_rollout_runs(tmp_path):
    env_id = TASKS["Hopper"].env_id
    for seed in (1, 2):
        _fake_run(tmp_path, f"Hopper_s{seed}", env_id, "dsac-t", seed, returns=[1.0, 2.0, 3.0],
                  bias=[9.0, 0.5 * seed, 0.5 * seed], wall=[1.0, 2.0, 3.0], evals=[0.0] * 3,
                  truncated=[9.0, 10.0 + seed, 10.0 + seed])
    write_report(tmp_path)
    rep = tmp_path / "report"
    # the authors' estimator beside the paper's column; the completed one in its own table
    cells = _cells(rep / "table_bias.md", "Hopper")
    assert cells[0] == "**11.50 ± 0.50**" and float(cells[1]) == TASKS["Hopper"].paper_bias
    assert _cells(rep / "table_bias_rollout.md", "Hopper") == ["**0.75 ± 0.25**"]
    assert "completed past the time limit" in (rep / "table_bias_rollout.md").read_text()


def test_a_report_of_a_sweep_under_way_names_its_missing_and_short_runs(tmp_path):
    env_id = TASKS["Hopper"].env_id
    for seed in (1, 2):
        _fake_run(tmp_path, f"Hopper_s{seed}", env_id, "dsac-t", seed, returns=[1.0, 2.0, 3.0],
                  bias=[0.0] * 3, wall=[1.0, 2.0, 3.0], evals=[0.0] * 3)
    short = tmp_path / "runs" / "Hopper_s2" / "progress.csv"
    short.write_text("\n".join(short.read_text().splitlines()[:2]) + "\n")  # stopped at 500
    planned = [{"name": f"Hopper_s{s}", "env_id": env_id, "algo": "dsac-t", "seed": s,
                "reward_scale": 1.0, "iterations": 1000} for s in (1, 2, 3)]
    (tmp_path / "sweep.json").write_text(json.dumps({"experiment": "benchmark", "runs": planned}))
    write_report(tmp_path)
    table = (tmp_path / "report" / "table_return.md").read_text()
    assert _cells(tmp_path / "report" / "table_return.md", "Hopper")[0] == (
        "**3.0 ± 0.0 (1 of 3 seeds: s2 at 500 of 1,000 iterations, s3 missing)**")
    assert "says which are missing or short" in table
