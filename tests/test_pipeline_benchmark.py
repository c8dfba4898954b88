"""benchmarks/pipeline.py: interleaved rounds of learner, sampler and trainer, medians and the
packing bound's fraction with its range over the rounds."""

import subprocess
import sys

import pytest

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("pipeline")


@pytest.mark.slow
def test_rounds_give_medians_and_the_fraction_with_its_range():
    res = MODULE.measure("Pendulum-v1", "paper", "dsac-t", seconds=1.0, rounds=3)
    assert res["rounds"] == 3 and res["seconds_per_part_per_round"] == pytest.approx(1 / 3, abs=1e-3)
    for key in ("learner_it_s", "sampler_it_s", "trainer_it_s", "packing_bound_it_s",
                "update_core_ms", "sampling_core_ms"):
        assert res[key] > 0, key
    rounds = res["per_round"]
    assert all(len(v) == 3 for v in rounds.values())
    # each round's bound from its own CPU times, its fraction from its own trainer rate
    for u, c, bound, t, f in zip(rounds["update_core_ms"], rounds["sampling_core_ms"],
                                 rounds["packing_bound_it_s"], rounds["trainer_it_s"],
                                 rounds["fraction_of_bound"]):
        assert bound == pytest.approx(res["cores"] * 1e3 / (u + c), rel=1e-3)
        assert f == pytest.approx(t / bound, rel=1e-3)
    fractions = sorted(rounds["fraction_of_bound"])
    assert res["fraction_of_bound"] == pytest.approx(fractions[1], abs=1e-3)  # the median
    assert res["fraction_of_bound_range"] == pytest.approx([fractions[0], fractions[2]], abs=1e-3)
    steal = rounds["steal_fraction"]
    assert all(x is None or 0 <= x <= 1 for x in steal) and res["steal_fraction"] in (
        None, pytest.approx(sorted(steal)[1], abs=1e-3))
    assert res["trainer_it_s"] == pytest.approx(sorted(rounds["trainer_it_s"])[1], abs=0.01)
    assert res["packing_bound_it_s"] == pytest.approx(sorted(rounds["packing_bound_it_s"])[1],
                                                      abs=0.01)
    # the paper protocol's 20 env steps per iteration
    assert res["trainer_env_steps_s"] == pytest.approx(20 * res["trainer_it_s"], rel=1e-3)
    assert res["bound_env_steps_s"] == pytest.approx(20 * res["packing_bound_it_s"], rel=1e-3)


def test_bad_rounds_are_refused_before_any_work():
    with pytest.raises(ValueError, match="rounds must be at least 1"):
        MODULE.measure("Pendulum-v1", "paper", "dsac-t", seconds=1.0, rounds=0)
    out = subprocess.run([sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--rounds", "0",
                          "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "--rounds must be at least 1" in out.stderr
    assert out.stdout.strip() == ""  # no result line
