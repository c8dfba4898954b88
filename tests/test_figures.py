"""The figures the pages quote, recomputed from the files the pages name: a table in README or
docs/ that a result file backs must be what that file gives, so a rerun that replaces the
file and forgets the page (or a page edited by hand) fails here."""

import json
import re
from pathlib import Path

import pytest

from conftest import benchmark_script

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _rows(page: Path | list[Path], first_cell: str) -> list[list[str]]:
    """The cells of every table row of ``page`` (or of each of the pages) whose first cell is
    ``first_cell``, bold marks removed."""
    out = []
    pages = page if isinstance(page, list) else [page]
    for line in (line for p in pages for line in p.read_text().splitlines()):
        cells = [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0] == first_cell:
            out.append(cells)
    return out


def test_the_loop_breakdown_tables_are_the_scripts_summary_of_their_file():
    lb, _ = benchmark_script("loop_breakdown")
    data = json.loads((DOCS / "benchmarks/peers/loop_breakdown.json").read_text())
    page = (DOCS / "benchmarks/peers.md").read_text()
    ratios = {}
    for result in data["results"]:
        table = [line for line in lb.summarise(result, "sbx-sac") if line.startswith("|")]
        assert "\n".join(table) in page, result["env"]
        row = next(line for line in table if line.startswith("| dsact-se-256relu |"))
        ratios[result["env"]] = row.strip("| ").split(" | ")[-1]
        roof = [line for line in lb.roofline(result, reference="sbx-sac") if line.startswith("| ")]
        for line in roof[1:]:  # Pendulum's roofline rows, as the page quotes them
            if result["env"] == "Pendulum-v1":
                assert line.rsplit(" |", 1)[0] in page, line
    readme = (ROOT / "README.md").read_text()
    assert (f"**{ratios['Pendulum-v1']}x SBX SAC's env steps per second**" in readme
            and f"**{ratios['HalfCheetah-v5']}x** on HalfCheetah-v5" in readme)


def _fmt(row: dict, key: str, digits: int) -> str:
    return f"{row[key]:.{digits}f}"


#: The robot's pages: the application, its two reward-study pages and deployment.
ROBOT_PAGES = sorted(DOCS.glob("robot*.md"))

ROBOT_COLUMNS = [("success_rate", 2), ("collision_rate", 2), ("left_corridor_rate", 2),
                 ("mean_lateral_error_m", 2), ("max_lateral_error_m", 2), ("rejoined_rate", 2),
                 ("mean_time_to_complete_s", 1), ("accel_rate_m_s3", 2),
                 ("angular_accel_rate_rad_s3", 2)]


@pytest.mark.parametrize("table", sorted(str(p.relative_to(DOCS)) for p in
                                         (DOCS / "robot").glob("v*/table_100_*.json")))
def test_the_robot_pages_rows_are_their_100_scenario_files(table):
    data = json.loads((DOCS / table).read_text())
    page = ROBOT_PAGES
    sources = dict(c.split("=", 1) for c in data["controllers"] if "=" in c)
    checked = 0
    for row in data["rows"]:
        label = row["controller"].split("=")[0]
        source = sources.get(label, "")
        if label == "classical" or row["perturbation"] != "nominal":
            continue
        ckpt = re.search(r"ckpt_(\d+)\.msgpack$", source)
        if ckpt and not label.endswith("k"):  # the page names the checkpoint: "v4 s2 160k"
            label = f"{label} {int(ckpt.group(1)) // 1000}k"
        shown = [cells for cells in _rows(page, label) if cells[1] == row["path"]]
        assert shown, f"{label} on {row['path']} ({table}) is not on the page"
        assert shown[0][2:] == [_fmt(row, k, d) for k, d in ROBOT_COLUMNS], (label, row["path"])
        checked += 1
    assert checked >= 4


def test_the_shipped_robot_policys_100_scenario_table_is_its_file():
    data = json.loads((DOCS / "robot/eval_v2_100.json").read_text())
    v0 = json.loads((DOCS / "robot/eval_100_scenarios.json").read_text())
    page = DOCS / "robot.md"
    rows = data["rows"] + [dict(r, controller="DSAC-T (v0 policy)", rejoined_rate=None)
                           for k, r in v0.items() if k.startswith("dsac-t_")]
    for row in rows:
        label = row["controller"].split("=")[0]
        path = row["path"] if row["path"] == "straight" else "curved (not trained on)"
        if not label.startswith("DSAC-T (shipped"):
            path = row["path"]
        shown = [c for c in _rows(page, label) if c[1] == path and len(c) == 12]
        assert shown, (label, path)
        cells = shown[0]
        want = [_fmt(row, "success_rate", 2), _fmt(row, "collision_rate", 2),
                _fmt(row, "left_corridor_rate", 2), _fmt(row, "timeout_rate", 2)]
        assert cells[2:6] == want, (label, path)
        assert cells[7] == (f"{row['mean_lateral_error_m']:.3f} /"
                            f" {row['max_lateral_error_m']:.3f}"), (label, path)
        assert cells[8:10] == [_fmt(row, "mean_free_speed_error_m_s", 3),
                               _fmt(row, "mean_time_to_complete_s", 1)], (label, path)
        if label.startswith("DSAC-T (shipped"):
            assert cells[6] == _fmt(row, "rejoined_rate", 2)
            assert cells[10:] == [_fmt(row, "accel_rate_m_s3", 3),
                                  _fmt(row, "angular_accel_rate_rad_s3", 3)], (label, path)


def test_the_crossq_flops_the_page_quotes_are_the_scripts_count():
    lb, _ = benchmark_script("loop_breakdown")
    page = (DOCS / "benchmarks/mujoco-100k.md").read_text()
    fast, crossq = (lb.update_gflop(n, "HalfCheetah-v4") for n in ("dsact-fast", "sbx-crossq-256"))
    assert f"counts {fast:.3f} and {crossq:.3f}" in page
    assert re.search(r"the same 0\.41 GFLOP", page) and round(fast, 2) == round(crossq, 2) == 0.41


HOPPER_ROWS = {  # the page's row -> its run in docs/benchmarks/mujoco-100k/hopper_runs
    "nothing (gamma 0.999, log-std bound 0.5)": "hopper-v4-fast-asis-s1",
    "`--log-std-max 2`": "hopper-v4-fast-lsm2-s1", "`--gamma 0.99`": "hopper-v4-fast-g099-s1",
    "`--gamma 0.99 --log-std-max 2`": "hopper-v4-fast-g099-lsm2-s1",
    "`--gamma 0.99 --log-std-max 2`, seed 2": "hopper-v4-fast-g099-lsm2-s2",
    "`--gamma 0.99 --log-std-max 2 --alpha-lr 1e-3 --actor-norm batchrenorm` (SBX's settings)":
        "hopper-v4-fast-sbxlike-s1"}


def test_the_hopper_variants_table_is_the_report_rule_on_its_runs():
    from dsact.experiments.metrics import load_run, return_at_env_steps

    page = DOCS / "benchmarks/mujoco-100k.md"
    runs = DOCS / "benchmarks/mujoco-100k/hopper_runs"
    assert sorted(HOPPER_ROWS.values()) == sorted(p.name for p in runs.iterdir())
    for label, name in HOPPER_ROWS.items():
        rec = load_run(runs / name)
        want = [f"{return_at_env_steps(rec.progress, m):,.0f}" for m in (25_000, 50_000, 100_000)]
        (cells,) = _rows(page, label)
        assert cells[1:4] == want, label


def test_the_deployment_latencies_are_their_file():
    data = json.loads((DOCS / "robot/deploy_latency.json").read_text())
    page = (DOCS / "robot-deployment.md").read_text()
    for res in data["bench"]:
        cells = [" / ".join(f"{res[f'{kind}_{q}_ms']:.3f}" for q in ("median", "p99", "max"))
                 for kind in ("numpy", "onnx")]
        assert f"{res['obs_dim']} -> {res['act_dim']} | {cells[0]} | {cells[1]} |" in page, res
    drive = data["drive"]
    assert (f"{drive['cycles']} cycles, **{drive['missed_deadlines']} missed deadlines**, cycle"
            f" jitter {drive['jitter_ms']:.3f} ms" in " ".join(page.split()))
    assert f"action latency median {drive['action_median_ms']:.3f} / p99" in " ".join(page.split())
    assert f"steal_fraction\n{data['steal_fraction']:g}" in page or \
        f"steal_fraction {data['steal_fraction']:g}" in " ".join(page.split())


def test_the_residual_tasks_selection_table_is_its_files():
    """docs/robot.md's v8 selection table: each seed's checkpoints, every 10k, on the selection
    set, from docs/robot/v8/selection/s<seed>_<k>k.json; the warm-up's 10k checkpoints score
    the classical controller's row exactly (their actor had not moved)."""
    folder = DOCS / "robot/v8/selection"
    classical = json.loads((folder / "classical.json").read_text())
    keys = {"success": "success_rate", "collision": "collision_rate",
            "mean lateral (m)": "mean_lateral_error_m"}
    checked = 0
    for seed in ("1", "2", "3"):
        rows = {c[1]: c[2:] for c in _rows(DOCS / "robot.md", seed) if len(c) == 12}
        for k, cells in zip(range(10, 101, 10), zip(*rows.values())):
            res = json.loads((folder / f"s{seed}_{k}k.json").read_text())
            want = [f"{res[keys[name]]:.2f}" for name in rows if name in keys]
            want.append(f"{res['accel_rate_m_s3']:.2f}, {res['angular_accel_rate_rad_s3']:.2f}")
            assert list(cells) == want, (seed, k)
            checked += 1
        first = json.loads((folder / f"s{seed}_10k.json").read_text())
        assert all(first[key] == classical[key] for key in keys.values())
    assert checked == 30


def test_the_residual_cycle_latency_the_deployment_page_quotes_is_its_file():
    data = json.loads((DOCS / "robot/v8/deploy_bench_s2_70k.json").read_text())
    page = " ".join((DOCS / "robot-deployment.md").read_text().split())
    assert f"the numpy runtime alone takes {data['numpy_median_ms']:.3f} ms at the median (p99 {data['numpy_p99_ms']:.3f})" in page
    assert f"the classical controller {data['classical_median_ms']:.3f} (p99 {data['classical_p99_ms']:.3f})" in page
    assert (f"the whole residual action {data['residual_cycle_median_ms']:.3f} ms (p99"
            f" {data['residual_cycle_p99_ms']:.3f} ms)") in page
