"""benchmarks/reward_scale.py: the plan (scale 1 once), and a tiny real study whose runs
start alpha where their variant says and whose report has every group."""

import csv
import json
import math
import subprocess
import sys

import pytest

from conftest import benchmark_script, progress_rows

MODULE, SCRIPT = benchmark_script("reward_scale")


@pytest.fixture(scope="module")
def study():
    return MODULE


@pytest.mark.slow
def test_a_tiny_study_trains_each_variant_and_reports(tmp_path, study):
    tiny = ("--hidden-sizes 16 16 --warmup 100 --batch-size 16 --eval-episodes 2"
            " --no-tensorboard")
    cmd = [sys.executable, str(SCRIPT), "--env", "InvertedDoublePendulum", "--scales", "0.01",
           "1", "--seeds", "1", "--iterations", "20", "--eval-every", "10", "--jobs", "2",
           "--out", str(tmp_path), "--train-args", tiny]
    subprocess.run(cmd, check=True, capture_output=True, timeout=900)
    names = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert names == ["dsac-t__alpha-fixed__rs0.01__s1", "dsac-t__alpha-follows__rs0.01__s1",
                     "dsac-t__alpha-follows__rs1__s1"]  # scale 1 is trained once
    for name in names:
        cfg = json.loads((tmp_path / "runs" / name / "config.json").read_text())
        assert cfg["algo"]["init_alpha_scaling"] == ("follow" if "follows" in name else "fixed")
        # alpha after 10 updates of lr 3e-4 is still within 1% of where it started
        alpha = float(progress_rows(tmp_path / "runs" / name / "progress.csv")[0]["alpha"])
        start = math.exp(cfg["algo"]["init_log_alpha"]) * (
            cfg["run"]["reward_scale"] if "follows" in name else 1.0)
        assert alpha == pytest.approx(start, rel=0.01)
    with open(tmp_path / "reward_scale.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(math.isfinite(float(r["last5_return"])) for r in rows)
    table = (tmp_path / "reward_scale.md").read_text().splitlines()
    assert len(table) == 2 + 4  # scale 1 shown in both variants' rows
    assert (tmp_path / "reward_scale.png").stat().st_size > 10_000


def test_variants_narrow_the_plan_but_scale_1_is_always_trained_once(study):
    import argparse
    args = argparse.Namespace(env="Pendulum-v1", algos=["dsac-t", "dsac-t-no-va"],
                              scales=[0.01, 1.0, 10.0], seeds=[1], iterations=100,
                              eval_every=None, protocol="paper", train_args="",
                              variants=["alpha-fixed"])
    names = [r.name for r in study.plan(args)]
    assert names == ["dsac-t__alpha-fixed__rs0.01__s1", "dsac-t__alpha-follows__rs1__s1",
                     "dsac-t__alpha-fixed__rs10__s1", "dsac-t-no-va__alpha-fixed__rs0.01__s1",
                     "dsac-t-no-va__alpha-follows__rs1__s1", "dsac-t-no-va__alpha-fixed__rs10__s1"]
    fixed = [r for r in study.plan(args) if "fixed" in r.name]
    assert all(r.extra[-2:] == ["--init-alpha-scaling", "fixed"] for r in fixed)
    args.variants = ["alpha-follows"]
    follows = study.plan(args)
    assert len(follows) == 6
    assert all(r.extra[-2:] == ["--init-alpha-scaling", "follow"] for r in follows)


def test_merging_the_docs_csv_reproduces_the_docs_table(tmp_path):
    docs = SCRIPT.parent.parent / "docs" / "benchmarks"
    cmd = [sys.executable, str(SCRIPT), "--report-only", "--out", str(tmp_path), "--merge",
           str(docs / "reward_scale_se_HalfCheetah-v5.csv")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "reward_scale.md").read_text() == \
        (docs / "reward_scale_se_HalfCheetah-v5.md").read_text()
    assert (tmp_path / "reward_scale.png").stat().st_size > 10_000
