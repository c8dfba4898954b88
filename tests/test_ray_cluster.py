"""A two-node Ray cluster on this machine (``ray.cluster_utils.Cluster``: a head and a second
node, each its own raylet): the asynchronous samplers are placed on the second node by a
custom resource (``--sampler-resource``), the learner joins the cluster by its address
(``--ray-address``), trains a few hundred iterations, and the progress columns, the replay
ratio and the policy lag are those the rate limiter promises.

Marked ``ray`` and ``slow`` (starting two nodes takes ~15 s)."""

import numpy as np
import pytest

from dsact.config import build_config
from dsact.training import Trainer

from conftest import progress_rows


@pytest.fixture(scope="module")
def two_nodes():
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    second = cluster.add_node(num_cpus=2, resources={"samplers": 2})
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, logging_level="warning")
    yield ray, cluster, second
    ray.shutdown()
    cluster.shutdown()


@pytest.mark.slow
@pytest.mark.ray
def test_async_samplers_on_a_second_node_hold_the_ratio(tmp_path, two_nodes):
    ray, cluster, second = two_nodes
    head_id = ray.get_runtime_context().get_node_id()
    iterations = 300
    cfg = build_config(
        env_id="Pendulum-v1", seed=5, hidden_sizes=[32, 32], batch_size=32, warmup=200,
        samples_per_iteration=4, num_envs=2, sampler="ray-async", num_samplers=2,
        sampler_resource="samplers", ray_address=cluster.address, eval_every=100,
        eval_episodes=2, checkpoint_every=0, progress=False, tensorboard=False,
        iterations=iterations)
    trainer = Trainer(cfg, tmp_path / "run")
    try:
        nodes = trainer.sampler.node_ids()
        trainer.run(iterations)
        limiter = trainer.sampler.limiter
    finally:
        trainer.close()
    assert nodes == [second.node_id] * 2 and second.node_id != head_id
    rows = progress_rows(tmp_path / "run" / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == [100, 200, 300]
    assert {"policy_lag_mean", "policy_lag_max", "updates_per_env_step",
            "sampler_restarts"} <= set(rows[0])
    for r in rows:  # 1 update per 4 env steps, within 2 iterations (8 env steps)
        n, e = int(r["iteration"]), int(r["env_steps"]) - 200
        assert float(r["updates_per_env_step"]) == pytest.approx(n / e)
        assert abs(e / 4 - n) <= 2
        assert 0 <= float(r["policy_lag_mean"]) <= float(r["policy_lag_max"])
    assert limiter.updates == iterations and abs(limiter.inserted / 4 - iterations) <= 2
    assert np.isfinite(float(rows[-1]["eval_return_mean"]))
