"""benchmarks/ray_evaluator.py on a tiny run: both runs trained, the figures are consistent."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ray_evaluator.py"


@pytest.mark.slow
@pytest.mark.ray
def test_the_benchmark_times_a_local_and_a_ray_evaluator_run():
    pytest.importorskip("ray")
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--env", "Pendulum-v1", "--iterations", "40",
         "--eval-every", "20", "--eval-episodes", "2", "--rounds", "1", "--json", "--train-args",
         "--warmup 100 --batch-size 16 --hidden-sizes 16 16"],
        check=True, capture_output=True, text=True, timeout=900)
    res = json.loads(out.stdout.splitlines()[-1])
    (x,) = res["rounds"]
    assert res["evaluations"] == 2
    # the loop is part of the process; the local run's evaluations are part of its loop
    assert 0 < x["local_loop_s"] < x["local_wall_s"] and 0 < x["ray_loop_s"] < x["ray_wall_s"]
    assert 0 < x["local_eval_s"] < x["local_loop_s"]
    assert res["ray_over_local"] == pytest.approx(x["ray_wall_s"] / x["local_wall_s"], abs=1e-3)
