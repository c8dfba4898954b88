"""benchmarks/carracing.py's analysis: the random policy on exactly a run's evaluation
episodes (with the run's frame skip), the curve, CSV and summary."""

import csv

import numpy as np

from dsact.config import build_config
from dsact.envs import make_env
from dsact.evaluate import Evaluator
from dsact.training import Trainer

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("carracing")


def test_random_policy_on_the_runs_episodes_and_the_report(tmp_path, tiny_hparams):
    cfg = build_config(env_id="Pendulum-v1", action_repeat=2, iterations=20, seed=3,
                       **tiny_hparams)
    t = Trainer(cfg, tmp_path / "run")
    t.run(20)
    t.close()
    out = tmp_path / "report"
    assert MODULE.main(["--run-dir", str(tmp_path / "run"), "--out", str(out),
                        "--full-episodes", "2"]) == 0
    rows = list(csv.DictReader(open(out / "curve.csv")))
    assert [int(r["iteration"]) for r in rows] == [10, 20]
    # the same uniform actions, held 2 frames, on evaluation index = iteration's start states
    rng = np.random.default_rng(0)
    ev = Evaluator([lambda: make_env("Pendulum-v1", action_repeat=2) for _ in range(2)], 2,
                   cfg.run.seed + 1_000_003, "Pendulum-v1")
    for r in rows:
        want = ev.run(lambda obs: rng.uniform(-2.0, 2.0, (len(obs), 1)).astype(np.float32),
                      index=int(r["iteration"]))
        assert float(r["random_mean"]) == round(float(want.mean()), 2)
    summary = (out / "summary.md").read_text()
    assert "action repeat 2" in summary and (out / "curve.png").stat().st_size > 1000
    # the saved policies and the random one, on whole episodes
    assert all(f"- {name} policy: " in summary for name in ("final", "best", "random"))
