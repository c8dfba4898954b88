"""benchmarks/defaults_grid.py: the score that picks the defaults, and a tiny real grid."""

import csv
import json
import subprocess
import sys

import pytest

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("defaults_grid")


@pytest.fixture(scope="module")
def grid():
    return MODULE


def _rows(grid, value):
    return [{"task": task, "critic_loss": loss, "init_log_alpha": a, "seed": seed,
             "final_return": value(task, loss, a, seed), "mean_return": 0.0}
            for task in ("A", "B") for loss, a in grid.cells() for seed in (1, 2)]


def test_score_places_each_cell_between_the_worst_and_the_best(grid):
    # task A: official-2025/a1 best (10), paper/a0 worst (0); task B: the reverse order
    order = [c for c in grid.cells()]

    def value(task, loss, a, seed):
        rank = order.index((loss, a))
        return float(rank * 2 if task == "A" else (5 - rank)) + (seed - 1.5)

    score = grid.scores(_rows(grid, value))
    assert score[("official-2025", 1.0)] == pytest.approx((1.0 + 0.0) / 2)
    assert score[("paper", 0.0)] == pytest.approx((0.0 + 1.0) / 2)
    # a task some cell lacks runs of is left out of every score
    rows = [r for r in _rows(grid, value) if not (r["task"] == "B" and r["critic_loss"] == "official")]
    assert grid.scores(rows)[("official-2025", 1.0)] == pytest.approx(1.0)


def test_a_narrowed_grid_scores_and_reports_only_the_cells_it_ran(grid, tmp_path):
    ran = {("paper", 0.0): 0.0, ("paper", 1.0): 3.0, ("official-2025", 0.0): 1.0,
           ("official-2025", 1.0): 2.0}
    rows = [r for r in _rows(grid, lambda task, loss, a, seed: ran.get((loss, a), 0.0))
            if (r["critic_loss"], r["init_log_alpha"]) in ran]
    score = grid.scores(rows)  # "official" was not run: the others still get scores
    assert score == pytest.approx({("paper", 0.0): 0.0, ("paper", 1.0): 1.0,
                                   ("official-2025", 0.0): 1 / 3, ("official-2025", 1.0): 2 / 3})
    table = grid.report(rows, tmp_path).splitlines()
    assert len(table) == 2 + 4 and not any(line.startswith("| official |") for line in table)
    assert "**1.00**" in next(line for line in table if line.startswith("| paper | 1 |"))


@pytest.mark.slow
def test_a_tiny_grid_runs_every_cell_and_reports(tmp_path, grid):
    tiny = ("--hidden-sizes 16 16 --warmup 100 --batch-size 16 --eval-episodes 2"
            " --no-tensorboard")
    cmd = [sys.executable, str(SCRIPT), "--tasks", "InvertedDoublePendulum", "--seeds", "1",
           "--iterations", "20", "--eval-every", "10", "--jobs", "2", "--out", str(tmp_path),
           "--train-args", tiny]
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    with open(tmp_path / "defaults_grid.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["critic_loss"], float(r["init_log_alpha"])) for r in rows) == sorted(grid.cells())
    for r in rows:  # each cell's run was trained with its own settings
        cfg = json.loads((tmp_path / grid.cell_name(r["critic_loss"], float(r["init_log_alpha"]))
                          / "runs" / "InvertedDoublePendulum__dsac-t__s1" / "config.json").read_text())
        assert (cfg["algo"]["critic_loss"], cfg["algo"]["init_log_alpha"]) == (
            r["critic_loss"], float(r["init_log_alpha"]))
    # all cells are one sweep (so --jobs stays filled), each cell's runs and logs in its folder
    sweep = json.loads((tmp_path / "sweep.json").read_text())["runs"]
    assert sorted(r["group"] for r in sweep) == sorted(grid.cell_name(*c) for c in grid.cells())
    assert all((tmp_path / r["group"] / f"{r['name']}.log").is_file() for r in sweep)
    assert not (tmp_path / "runs").exists()
    table = (tmp_path / "defaults_grid.md").read_text().splitlines()
    assert len(table) == 2 + len(grid.cells()) and table[0].startswith("| critic_loss |")
    assert sum("**" in line for line in table) == 1  # the best cell is marked


@pytest.mark.slow
def test_critic_losses_and_init_log_alphas_narrow_the_sweep(tmp_path):
    tiny = "--hidden-sizes 16 16 --warmup 100 --batch-size 16 --eval-episodes 2 --no-tensorboard"
    subprocess.run([sys.executable, str(SCRIPT), "--tasks", "Pendulum-v1", "--seeds", "1",
                    "--iterations", "20", "--eval-every", "10", "--critic-losses", "official",
                    "--init-log-alphas", "1", "--out", str(tmp_path), "--train-args", tiny],
                   check=True, capture_output=True, timeout=600)
    sweep = json.loads((tmp_path / "sweep.json").read_text())["runs"]
    assert [(r["group"], r["name"]) for r in sweep] == [("official__a1", "Pendulum-v1__dsac-t__s1")]
    assert (tmp_path / "defaults_grid.md").read_text().count("\n") == 3  # header, rule, one cell


DOCS = SCRIPT.parent.parent / "docs" / "benchmarks"


def test_merging_the_docs_csv_reproduces_the_docs_table_and_a_new_run_replaces_its_row(tmp_path):
    docs_csv = DOCS / "defaults_grid_se_HalfCheetah-v5.csv"
    cmd = [sys.executable, str(SCRIPT), "--report-only", "--out", str(tmp_path), "--merge",
           str(docs_csv)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "defaults_grid.md").read_text() == \
        (DOCS / "defaults_grid_se_HalfCheetah-v5.md").read_text()
    assert (tmp_path / "defaults_grid.csv").read_text() == docs_csv.read_text()

    from dsact.experiments.metrics import merge_earlier_rows
    new = {"task": "HalfCheetah-v5", "critic_loss": "paper", "init_log_alpha": 0.0, "seed": 2,
           "final_return": -1.0, "mean_return": -2.0}
    rows = merge_earlier_rows(docs_csv, [new], ("task", "critic_loss", "init_log_alpha", "seed"),
                              ("init_log_alpha", "seed", "final_return", "mean_return"))
    earlier = docs_csv.read_text().splitlines()[1:]
    assert len(rows) == len(earlier) and rows.count(new) == 1
    same_cell = [r for r in rows if (r["critic_loss"], r["init_log_alpha"]) == ("paper", 0.0)]
    assert sorted(r["seed"] for r in same_cell) == [1, 2, 3]
    assert all(isinstance(r["final_return"], float) for r in rows)


def test_merge_refuses_a_missing_file_and_another_studys_csv(tmp_path):
    for path, why in [(tmp_path / "nope.csv", "no such file"),
                      (DOCS / "reward_scale_se_HalfCheetah-v5.csv", "has no column(s) task")]:
        cmd = [sys.executable, str(SCRIPT), "--report-only", "--out", str(tmp_path),
               "--merge", str(path)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert p.returncode == 1 and why in p.stderr, p.stderr
