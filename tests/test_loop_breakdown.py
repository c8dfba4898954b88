"""benchmarks/loop_breakdown.py: the table's arithmetic on made-up rounds, and a real tiny
measurement whose named parts account for the loop's time (within 10%)."""

import importlib.util

import pytest

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("loop_breakdown")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_table_gives_ms_per_env_step_other_covered_and_the_ratio():
    result = {"env": "X", "steal_fraction": [0.01, None], "rounds": {
        "dsact-se": [{"wall_s": 1.0, "steps": 100, "parts_s": {"env step": 0.2, "update wait": 0.7}},
                     {"wall_s": 2.0, "steps": 100, "parts_s": {"env step": 0.4, "update wait": 1.4}}],
        "sbx-sac": [{"wall_s": 2.0, "steps": 100, "parts_s": {"env step": 0.2, "update": 1.6}},
                    {"wall_s": 2.0, "steps": 100, "parts_s": {"env step": 0.2, "update": 1.6}}],
    }}
    lines = MODULE.summarise(result)
    head = _cells(lines[0])
    assert head[:4] == ["run", "env step", "update wait", "update"]  # the loop's order
    row = dict(zip(head, _cells(lines[2])))
    assert row["env step"] == "3.00" and row["update wait"] == "10.50"  # medians of 2|4, 7|14
    assert row["ms per env step"] == "15.00" and row["other"] == "1.50"
    assert row["covered"] == "0.90"
    # per round 100/1 vs 50 and 50 vs 50, median 1.5
    assert row["env steps/s"] == "75.0" and row[f"vs {MODULE.REFERENCE}"] == "1.50"
    ref = dict(zip(head, _cells(lines[3])))
    assert ref[f"vs {MODULE.REFERENCE}"] == "--" and ref["update"] == "16.00"
    assert lines[-1] == "steal_fraction per round: 0.010"
    other = MODULE.summarise(result, reference="dsact-se")  # the ratios against another run
    assert _cells(other[0])[-1] == "vs dsact-se"
    assert _cells(other[2])[-1] == "--" and _cells(other[3])[-1] == "0.75"  # median of 50/100, 50/50


def test_a_timer_counts_only_while_on():
    timers = MODULE.Timers()
    f = timers.wrap("x", lambda v: v + 1)
    assert f(1) == 2 and timers.total == {}
    timers.on = True
    assert f(2) == 3 and timers.total["x"] > 0


@pytest.mark.slow
def test_the_named_parts_account_for_the_measured_time():
    runs = ["dsact-fast"] + (["sbx-crossq-256"] if importlib.util.find_spec("sbx") else [])
    res = MODULE.measure("Pendulum-v1", runs, rounds=1, steps=60, warmup_steps=300, seed=1)
    for name in runs:
        (r,) = res["rounds"][name]
        assert r["steps"] == 60 and r["wall_s"] > 0
        covered = sum(r["parts_s"].values()) / r["wall_s"]
        assert 0.9 <= covered <= 1.0, (name, covered, r)


def test_the_roofline_table_takes_the_update_and_the_rest_of_the_step_apart():
    result = {"env": "X", "steal_fraction": [], "matmul_peak_gflops": 50.0,
              "update_gflop": {"dsact-se": 0.5, "sbx-sac": 0.4}, "rounds": {
                  "dsact-se": [{"wall_s": 2.0, "steps": 100,
                                "parts_s": {"update dispatch": 0.2, "update wait": 1.3}}],
                  "sbx-sac": [{"wall_s": 2.5, "steps": 100, "parts_s": {"update": 2.0}}]}}
    lines = MODULE.roofline(result)
    head = _cells(lines[0])
    mine = dict(zip(head, _cells(lines[2])))
    # 15 ms of update for 0.5 GFLOP = 33.3 GFLOP/s, 0.67 of 50; at the peak the update takes
    # 10 ms, plus the 5 ms of the rest of the step: 66.7 env steps/s
    assert mine["update ms per env step"] == "15.00" and mine["update GFLOP/s"] == "33.3"
    assert mine[head[4]] == "0.67" and mine[head[5]] == "66.7"
    ref = dict(zip(head, _cells(lines[3])))
    assert ref["update ms per env step"] == "20.00" and ref[head[5]] == "76.9"  # 1000 / (5 + 8)
    assert lines[-1] == f"1.5x {MODULE.REFERENCE}'s 40.0 env steps/s is 16.67 ms per env step in all."
    assert MODULE.update_ms(result["rounds"]["dsact-se"][0]) == pytest.approx(15.0)
