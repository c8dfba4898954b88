"""Ray samplers (``--sampler ray``): the same transitions as the local sampler, a killed
sampler replaced, errors from the samplers raised in the driver, checkpoints and resume.
Asynchronous samplers (``--sampler ray-async``): the ratio held, the lag and restarts logged,
a killed sampler replaced, checkpoints that hold everything collected, and resume.
The Ray evaluator (``--evaluator ray``): the local run's rows, a killed evaluator replaced.

Marked ``ray`` (a local Ray with 2 CPUs starts once for the module, ~10 s): ``pytest -m "not
ray"`` leaves them out. The config checks at the end need no Ray."""

import jax
import numpy as np
import pytest

from dsact.runs.checkpoint import list_checkpoints
from dsact.config import ConfigError, build_config
from dsact.training import Trainer, TrainingDivergedError, resume_run

from conftest import progress_rows

HP = dict(env_id="Pendulum-v1", seed=3, hidden_sizes=[32, 32], batch_size=32, warmup=200,
          eval_every=10, eval_episodes=2, checkpoint_every=0, progress=False, tensorboard=False)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield ray
    ray.shutdown()


def _train(run, iterations=30, callback=None, **kw):
    t = Trainer(build_config(iterations=iterations, **{**HP, **kw}), run)
    try:
        t.run(iterations, callback=callback)
    finally:
        t.close()
    return t, progress_rows(run / "progress.csv")


@pytest.mark.slow
@pytest.mark.ray
def test_one_ray_sampler_reproduces_the_local_run_and_two_run_alike(tmp_path, local_ray):
    _, local = _train(tmp_path / "local", num_envs=2)
    _, one = _train(tmp_path / "one", num_envs=2, sampler="ray", num_samplers=1)
    assert len(local) == 3 and one == local  # every logged figure, to the last digit
    t, two = _train(tmp_path / "two", num_envs=2, sampler="ray", num_samplers=2)
    assert [r["env_steps"] for r in two] == [r["env_steps"] for r in local]
    assert list(two[0]) == list(local[0])  # the same progress columns
    # Each sampler acts on one row instead of two: BLAS may round differently, nothing more.
    np.testing.assert_allclose([float(r["eval_return_mean"]) for r in two],
                               [float(r["eval_return_mean"]) for r in local], rtol=1e-3)
    assert t.sampler.restarts == [0, 0]
    assert t.sampler.env is None  # DSACT.get_env(): the envs live in the Ray actors


@pytest.mark.ray
def test_two_ray_samplers_store_what_two_local_envs_store(local_ray):
    """Transitions in the local sampler's step-major order, each env's own (its seed, its
    share of the driver's random numbers), across an episode end; the same counters."""
    from dsact.envs import env_spec, make_env
    from dsact.sampling.ray_samplers import RaySampler
    from dsact.sampling.vector import UniformPolicy, VectorSampler

    cfg = build_config(**{**HP, "num_envs": 2, "sampler": "ray", "num_samplers": 2})
    probe = make_env("Pendulum-v1")
    spec = env_spec("Pendulum-v1", probe.observation_space, probe.action_space)
    low, high = np.array(spec.act_low), np.array(spec.act_high)
    remote = RaySampler(cfg, spec)
    local = VectorSampler([lambda: make_env("Pendulum-v1")] * 2, cfg.run.seed, "Pendulum-v1")
    try:
        for steps in (7, 250):  # Pendulum's episodes end after 200 steps
            a = remote.collect(steps, UniformPolicy(low, high, np.random.default_rng(steps)))
            b = local.collect(steps, UniformPolicy(low, high, np.random.default_rng(steps)))
            assert set(a) == set(b)
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert remote.env_steps == local.env_steps == 2 * 257
        assert remote.pop_episode_returns() == local.pop_episode_returns() != []
    finally:
        remote.close()
        local.close()


@pytest.mark.slow
@pytest.mark.ray
def test_a_killed_sampler_is_replaced_and_the_run_goes_on(tmp_path, local_ray, capsys):
    pids = []

    def kill_one(info):
        if info["iteration"] == 12:
            worker = trainer.sampler.workers[1]
            pids.append(local_ray.get(worker.pid.remote()))
            local_ray.kill(worker, no_restart=True)

    trainer = Trainer(build_config(iterations=30, **{**HP, "num_envs": 2, "sampler": "ray",
                                                     "num_samplers": 2}), tmp_path / "run")
    try:
        trainer.run(30, callback=kill_one)
        assert trainer.sampler.restarts == [0, 1]
        new_pid = local_ray.get(trainer.sampler.workers[1].pid.remote())
    finally:
        trainer.close()
    assert pids and new_pid != pids[0]
    rows = progress_rows(tmp_path / "run" / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == [10, 20, 30]
    assert int(rows[-1]["env_steps"]) == 200 + 30 * 20  # the lost steps were collected again
    assert "Ray sampler 1 died" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ray
def test_a_sampler_error_reaches_the_driver_as_itself(tmp_path, local_ray):
    """NaN parameters make the samplers' actions non-finite; the trainer reports divergence."""
    def poison(info):
        if info["iteration"] == 5:
            trainer.state = trainer.state._replace(actor=jax.tree_util.tree_map(
                lambda x: x * np.nan, trainer.state.actor))

    trainer = Trainer(build_config(iterations=30, **{**HP, "sampler": "ray"}), tmp_path / "run")
    try:
        with pytest.raises(TrainingDivergedError, match="actions became non-finite"):
            trainer.run(30, callback=poison)
    finally:
        trainer.close()


@pytest.mark.slow
@pytest.mark.ray
def test_ray_run_stops_and_resumes_as_if_straight_through(tmp_path, local_ray):
    kw = dict(sampler="ray", num_envs=2, num_samplers=2, checkpoint_every=10)
    _, straight = _train(tmp_path / "straight", **kw)
    run = tmp_path / "run"
    _train(run, callback=lambda info: info["iteration"] < 15, **kw)
    assert [p.name for p in list_checkpoints(run)] == ["ckpt_000000010.msgpack"]
    resumed = resume_run(run)
    try:
        assert resumed.config.run.sampler == "ray" and resumed.iteration == 10
        resumed.run(30)
    finally:
        resumed.close()
    assert progress_rows(run / "progress.csv") == straight


@pytest.mark.parametrize("kw, match", [
    (dict(sampler="ray", num_envs=1, num_samplers=2), r"must be a multiple of num_samplers \(2\).*try --num-envs 2"),
    (dict(sampler="ray", host_acting=False), "needs --host-acting"),
    (dict(num_samplers=2), "read only with --sampler ray"),
    (dict(ray_address="auto"), "read only with --sampler ray or --evaluator ray"),
    (dict(sampler="dask"), "sampler must be local, ray, ray-async"),
    (dict(evaluator="dask"), "evaluator must be local or ray"),
    (dict(algo="ppo", evaluator="ray"), "evaluator"),
])
def test_sampler_settings_that_cannot_work_are_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        build_config(**{**HP, **kw})


@pytest.mark.parametrize("where", ["sampler", "evaluator"])
def test_the_ray_sampler_and_evaluator_refuse_an_env_instance(tmp_path, where):
    import gymnasium as gym

    with pytest.raises(ConfigError, match="cannot use an env instance"):
        Trainer(build_config(**{**HP, where: "ray"}), tmp_path / "run",
                env=gym.make("Pendulum-v1"))
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.ray
def test_the_ray_evaluator_logs_the_local_runs_rows(tmp_path, local_ray):
    """Training does not wait for the evaluation, and nothing else changes: every figure of
    every row but the times (progress_rows leaves them out) is the local run's; policy_best
    is the best row's policy."""
    from dsact.policy.jax_policy import Policy

    seen = []
    _, local = _train(tmp_path / "local", iterations=40)
    t, remote = _train(tmp_path / "remote", iterations=40, evaluator="ray",
                       callback=lambda info: seen.append(info.get("eval_iteration")))
    assert len(local) == 4 and remote == local
    assert t.evaluator.restarts == 0 and len(t.evaluator) == 0
    assert set(seen) - {None} <= {10, 20, 30, 40}  # rows reach the callback as they come back
    best = max(local, key=lambda r: float(r["eval_return_mean"]))
    meta = Policy.load(tmp_path / "remote" / "policy_best.msgpack").meta
    assert meta["iteration"] == int(best["iteration"]) and meta["env_steps"] == int(best["env_steps"])
    a = Policy.load(tmp_path / "remote" / "policy_best.msgpack")
    b = Policy.load(tmp_path / "local" / "policy_best.msgpack")
    obs = np.zeros((1, 3), np.float32)
    np.testing.assert_array_equal(a(obs), b(obs))


@pytest.mark.slow
@pytest.mark.ray
def test_a_killed_evaluator_is_replaced_and_its_evaluations_sent_again(tmp_path, local_ray, capsys):
    def kill_it(info):
        if info["iteration"] == 15:
            local_ray.kill(trainer.evaluator.worker, no_restart=True)

    _, local = _train(tmp_path / "local")
    trainer = Trainer(build_config(iterations=30, **{**HP, "evaluator": "ray"}), tmp_path / "run")
    try:
        trainer.run(30, callback=kill_it)
        assert trainer.evaluator.restarts == 1
    finally:
        trainer.close()
    rows = progress_rows(tmp_path / "run" / "progress.csv")
    assert rows == local
    assert "the Ray evaluator died" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ray
def test_an_env_the_samplers_cannot_make_is_a_clear_error(tmp_path, local_ray):
    """dsact-test/Point-v0 is registered by conftest in this process only, as a user's script
    would register its env: the samplers cannot make it."""
    with pytest.raises(ConfigError, match=r"could not start \(.*cannot make env .*my_module:MyEnv-v0"):
        Trainer(build_config(**{**HP, "env_id": "dsact-test/Point-v0", "sampler": "ray"}),
                tmp_path / "run")
    assert not (tmp_path / "run").exists()


# --- asynchronous samplers ----------------------------------------------------------------------

ASYNC = dict(sampler="ray-async", num_envs=2, num_samplers=2)  # 20 env steps per update


def _ratio_held(row, limiter):
    """The row's updates per env step is 1/20 within the tolerance's 2 iterations over the
    env steps inserted after the warm-up, and so is the limiter's at the end of the run."""
    n, e = int(row["iteration"]), int(row["env_steps"]) - 200  # the warm-up's 200 first
    assert float(row["updates_per_env_step"]) == pytest.approx(n / e)
    assert abs(n / e - 1 / 20) <= 2 / e + 1e-12
    assert limiter.updates == n and abs(n / limiter.inserted - 1 / 20) <= 2 / limiter.inserted


@pytest.mark.slow
@pytest.mark.ray
def test_async_samplers_hold_the_ratio_and_log_the_policy_lag(tmp_path, local_ray):
    t, rows = _train(tmp_path / "run", iterations=60, **ASYNC)
    assert [int(r["iteration"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    _ratio_held(rows[-1], t.sampler.limiter)
    assert t.sampler.limiter.updates == 60
    for r in rows:
        lag, worst = float(r["policy_lag_mean"]), float(r["policy_lag_max"])
        assert 0 <= lag <= worst and worst == int(worst)
        assert float(r["sampler_restarts"]) == 0
    assert np.isfinite(float(rows[-1]["eval_return_mean"]))
    # weights by version: at most one put per learner version handed out
    assert 1 <= t.sampler.published <= 60
    assert len(t.buffer) == t.env_steps == 200 + t.sampler.limiter.inserted  # none left out


@pytest.mark.slow
@pytest.mark.ray
def test_async_samplers_with_the_ray_evaluator(tmp_path, local_ray):
    """Neither envs nor evaluations hold the learner: one async sampler of two envs and the
    evaluator on the module's 2 CPUs; every row is logged, the ratio held, and each chunk
    counted with both envs' steps."""
    t, rows = _train(tmp_path / "run", iterations=30, sampler="ray-async", num_samplers=1,
                     num_envs=2, evaluator="ray")
    assert [int(r["iteration"]) for r in rows] == [10, 20, 30]
    assert t.evaluator.restarts == 0 and len(t.evaluator) == 0
    _ratio_held(rows[-1], t.sampler.limiter)
    assert t.sampler.chunk == 20
    assert t.env_steps == 200 + t.sampler.limiter.inserted == len(t.buffer)


@pytest.mark.slow
@pytest.mark.ray
def test_a_killed_async_sampler_is_replaced_and_the_ratio_holds(tmp_path, local_ray, capsys):
    def kill_one(info):
        if info["iteration"] == 25:
            local_ray.kill(trainer.sampler.workers[1], no_restart=True)

    trainer = Trainer(build_config(iterations=60, **{**HP, **ASYNC}), tmp_path / "run")
    try:
        trainer.run(60, callback=kill_one)
        assert trainer.sampler.restarts == [0, 1]
        limiter = trainer.sampler.limiter
    finally:
        trainer.close()
    rows = progress_rows(tmp_path / "run" / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    assert [float(r["sampler_restarts"]) for r in rows] == [0, 0, 1, 1, 1, 1]
    _ratio_held(rows[-1], limiter)
    assert "Ray sampler 1 died" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ray
def test_an_async_checkpoint_holds_everything_collected_and_resumes(tmp_path, local_ray):
    from dsact.runs import serialization

    run = tmp_path / "run"
    t, _ = _train(run, iterations=40, callback=lambda info: info["iteration"] < 25,
                  checkpoint_every=10, **ASYNC)
    ckpt = list_checkpoints(run)[-1]
    meta = serialization.read_meta(ckpt)
    assert ckpt.name == "ckpt_000000020.msgpack" and meta["iteration"] == 20
    # the chunks in flight were waited for: buffer, counters and limiter agree
    assert meta["env_steps"] == 200 + meta["limiter_inserted"] and meta["limiter_updates"] == 20
    resumed = resume_run(run)
    try:
        assert resumed.iteration == 20 and len(resumed.buffer) == meta["env_steps"]
        assert resumed.sampler.limiter.inserted == meta["limiter_inserted"]
        assert resumed.sampler.limiter.updates == 20
        saved = serialization.load_arrays(ckpt)[0]
        got = serialization.flatten_pytree(jax.device_get(resumed.state), "state/")
        for k, v in got.items():
            np.testing.assert_array_equal(v, saved[k], err_msg=k)
        resumed.run(40)
        limiter = resumed.sampler.limiter
    finally:
        resumed.close()
    rows = progress_rows(run / "progress.csv")
    assert [int(r["iteration"]) for r in rows] == [10, 20, 30, 40]
    assert limiter.updates == 40
    _ratio_held(rows[-1], limiter)
