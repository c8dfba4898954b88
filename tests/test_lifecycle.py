"""One run lifecycle: every way a run starts goes through dsact.training.lifecycle, and a user
adds side jobs to the loop as hooks."""

import numpy as np
import pytest

from dsact import DSACT
from dsact.config import ConfigError, build_config
from dsact.runs.serialization import load_arrays
from dsact.training import Fork, FromModel, Hook, TrainerBase, resume_run, start_run

from conftest import progress_rows


def _config(tiny_hparams, algo="dsac-t", **kw):
    hp = dict(tiny_hparams, eval_every=5)
    if algo == "ppo":
        hp.pop("warmup")
        hp.update(rollout_steps=40, batch_size=20, ppo_epochs=1)
    return build_config(env_id="dsact-test/Point-v0", algo=algo, iterations=20, seed=3,
                        **{**hp, **kw})


class Recorder(Hook):
    def __init__(self):
        self.iterations, self.safe = [], 0

    def after_iteration(self, run, info):
        self.iterations.append(info["iteration"])
        info["recorded"] = True

    def safe_point(self, run, info, due):
        self.safe += 1


def test_a_user_hook_sees_every_iteration_and_safe_point(tmp_path, tiny_hparams):
    seen = []
    trainer = start_run(_config(tiny_hparams, checkpoint_every=0), tmp_path / "run")
    hook = Recorder()
    trainer.run(7, callback=lambda info: seen.append(info.get("recorded")), hooks=[hook])
    trainer.close()
    assert hook.iterations == list(range(1, 8)) and hook.safe == 7  # off-policy: every iteration
    assert seen == [True] * 7  # the hook's additions reach the user's callback
    with pytest.raises(ConfigError, match="dsact.training.Hook"):
        start_run(_config(tiny_hparams), tmp_path / "other").run(3, hooks=[print])


def test_api_learn_takes_hooks(tmp_path, tiny_hparams):
    hook = Recorder()
    m = DSACT("dsact-test/Point-v0", seed=0, run_dir=tmp_path / "run",
              **{**tiny_hparams, "checkpoint_every": 0})
    m.learn(iterations=4, hooks=[hook])
    m.learn(iterations=2, hooks=[hook])
    m.close()
    assert hook.iterations == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("algo", ["dsac-t", "ppo"])
def test_the_four_starts(tmp_path, tiny_hparams, algo):
    """new, resume, continue-from-model and fork: the one lifecycle, for both loops."""
    cfg = _config(tiny_hparams, algo, checkpoint_every=10)
    a = start_run(cfg, tmp_path / "a")
    a.run(10)
    a.close()
    ckpt = sorted((tmp_path / "a" / "checkpoints").glob("ckpt_*.msgpack"))[-1]
    # resume: the same run, the same directory
    resumed = resume_run(tmp_path / "a", 20)
    assert (resumed.run_dir, resumed.iteration, resumed.resumed_from) == (tmp_path / "a", 10, ckpt)
    resumed.run(20)
    resumed.close()
    # fork: a new run from that checkpoint trains as the resumed one did
    arrays, meta = load_arrays(ckpt)
    fork = start_run(cfg, tmp_path / "fork", Fork(arrays, meta, ckpt))
    assert fork.iteration == 10
    fork.run(20)
    fork.close()
    assert progress_rows(tmp_path / "fork") == progress_rows(tmp_path / "a")[-2:]
    # continue from a model: its parameters and counters, in a new run (an on-policy
    # trainer adopts them too)
    m = DSACT.load(ckpt, run_dir=tmp_path / "m-src")
    m.save(tmp_path / "model.dsact")
    _, model_meta = load_arrays(tmp_path / "model.dsact")
    loaded = DSACT.load(tmp_path / "model.dsact")
    origin = FromModel(loaded._state, model_meta["iteration"], model_meta["env_steps"],
                       tmp_path / "model.dsact")
    cont = start_run(cfg, tmp_path / "cont", origin)
    assert (cont.iteration, cont.env_steps) == (10, int(meta["env_steps"]))
    np.testing.assert_array_equal(np.asarray(cont.state.step), np.asarray(loaded._state.step))
    cont.run(12)
    cont.close()
    assert isinstance(cont, TrainerBase) and cont.iteration == 12


def test_a_failed_fork_leaves_nothing_and_can_run_again(tmp_path, tiny_hparams):
    cfg = _config(tiny_hparams, checkpoint_every=10)
    a = start_run(cfg, tmp_path / "a")
    a.run(10)
    a.close()
    ckpt = sorted((tmp_path / "a" / "checkpoints").glob("ckpt_*.msgpack"))[-1]
    arrays, meta = load_arrays(ckpt)
    small = _config(tiny_hparams, checkpoint_every=10, buffer_size=100)  # 400 held
    with pytest.raises(ConfigError, match="does not fit"):
        start_run(small, tmp_path / "fork", Fork(arrays, meta, ckpt))
    assert not (tmp_path / "fork").exists() or not any((tmp_path / "fork").iterdir())
    fork = start_run(cfg, tmp_path / "fork", Fork(arrays, meta, ckpt))  # the directory is free
    assert fork.iteration == 10
    fork.close()
