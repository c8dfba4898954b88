"""benchmarks/published.py (the published MuJoCo rows from released result files) and
benchmarks/curves.py (run directories side by side), on made-up files."""

import csv
import subprocess
import sys

import pytest

from conftest import benchmark_script

PUB, PUB_SCRIPT = benchmark_script("published")
_, CURVES_SCRIPT = benchmark_script("curves")


def test_a_seed_is_read_at_a_logged_step_or_interpolated_between_close_ones():
    assert PUB.at({0.0: 0.0, 99_996.0: 500.0, 116_662.0: 900.0}, 100_000) == 500.0  # within 0.5%
    assert PUB.at({24_000.0: 100.0, 26_000.0: 300.0}, 25_000) == pytest.approx(200.0)
    assert PUB.at({16_666.0: 100.0, 33_332.0: 300.0}, 25_000) is None  # 67% of 25k apart
    assert PUB.at({0.0: 1.0, 50_000.0: 2.0}, 100_000) is None  # the log ends before


def _released(path, seeds_values):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["", "exp_name", "env_name", "seed", "metric", "env_step", "value"])
        k = 0
        for seed, value in seeds_values:
            for step, v in ((0, 0.0), (100_000, value)):
                w.writerow([k, "X", "Hopper-v4", seed, "avg_return", step, v])
                w.writerow([k + 1, "X", "Hopper-v4", seed, "avg_success", step, 0.0])
                w.writerow([k + 2, "X", "dog-run", seed, "avg_return", step, 9e9])
                k += 3


def test_rows_are_mean_min_max_over_seeds_of_the_tables_tasks_only(tmp_path):
    _released(tmp_path / "x.csv", [(0, 1000.0), (1, 2000.0), (2, 4500.0)])
    rows = PUB.rows("X", (tmp_path / "x.csv").read_text(), "src")
    (hopper,) = [r for r in rows if r["task"] == "Hopper-v4" and r["env_steps"] == 100_000]
    assert (hopper["seeds"], hopper["mean"], hopper["min"], hopper["max"]) == (3, 2500.0, 1000.0, 4500.0)
    (walker,) = [r for r in rows if r["task"] == "Walker2d-v4" and r["env_steps"] == 100_000]
    assert walker["seeds"] == 0 and walker["mean"] is None
    assert "| X | -- | 2,500 [1,000, 4,500] | -- | -- | -- | 0/3 |" in PUB.table(rows, 100_000)


def test_a_folder_without_the_released_file_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, str(PUB_SCRIPT), "--simbav2", str(tmp_path),
                        "--flashsac", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and p.stderr.strip().count("\n") == 0
    assert "has no results/" in p.stderr


def _run(path, returns):
    path.mkdir()
    (path / "progress.csv").write_text(
        "iteration,env_steps,eval_return_mean,alpha\n"
        + "".join(f"{k},{k + 256},{r},{0.5 / (k + 1)}\n" for k, r in enumerate(returns, 1)))


def test_curves_draws_runs_side_by_side_and_keeps_an_existing_figure(tmp_path):
    _run(tmp_path / "a-s1", [1.0, 2.0, 3.0])
    _run(tmp_path / "a-s2", [1.5, 2.5, 2.0])
    out = tmp_path / "fig.png"
    cmd = [sys.executable, str(CURVES_SCRIPT), str(tmp_path / "a-s1"), str(tmp_path / "a-s2"),
           "--out", str(out), "--keys", "eval_return_mean", "alpha", "entropy",
           "--label", f"{tmp_path / 'a-s1'}=a", f"{tmp_path / 'a-s2'}=a"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120,
                   env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    assert out.stat().st_size > 10_000
    before = out.read_bytes()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "name a new file" in p.stderr and out.read_bytes() == before
