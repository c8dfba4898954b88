"""Image observations: the conv encoder, the frame-once replay buffer, CarRacing's actions,
EnvPool's backend, and the whole pixel training path on a small rendered task."""

import json

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dsact import networks as nets
from dsact import registry
from dsact.algos.base import Batch
from dsact.bench import flops_per_iteration
from dsact.runs.checkpoint import list_checkpoints
from dsact.cli import main as cli_main
from dsact.config.resolve import check_for_observations
from dsact.config import ConfigError, build_config
from dsact.envs import (ActionRepeat, EndWithoutReward, EnvError, StackFrames, env_spec,
                        make_env, make_run_env)
from dsact.envs.tasks import PaperCarRacingActions, car_racing_actions
from dsact.evaluate import Evaluator
from dsact.policy.jax_policy import load_policy
from dsact.sampling.replay import FrameReplayBuffer, ReplayBuffer, replay_memory_bytes
from dsact.sampling.vector import VectorSampler
from dsact.training import Trainer, resume_run

from conftest import SMALL_ENCODER, SMALL_IMG, PixelPointEnv, progress_rows

PAPER_CHANNELS = (8, 16, 32, 64, 128, 256)
TINY_CHANNELS = (2, 2, 4, 4, 4, 8)
IMG = (96, 96, 3)


def _pixels(n, seed=0, shape=IMG):
    return np.random.default_rng(seed).integers(0, 256, (n, *shape), dtype=np.uint8)


# --- the encoder -------------------------------------------------------------------------------

@pytest.mark.slow
def test_encoder_takes_96x96x3_to_a_256_embedding_whose_field_is_the_whole_image():
    conv = nets.init_conv(jax.random.PRNGKey(0), 3, PAPER_CHANNELS)
    assert [l["w"].shape for l in conv] == [(4, 4, 3, 8), (3, 3, 8, 16), (3, 3, 16, 32),
                                           (3, 3, 32, 64), (3, 3, 64, 128), (3, 3, 128, 256)]
    assert nets.conv_output_shape(IMG, PAPER_CHANNELS) == (1, 1, 256)
    out = nets.conv_encoder(conv, jnp.asarray(_pixels(5)))
    assert out.shape == (5, 256) and out.dtype == jnp.float32
    # receptive field: 1 + sum (k - 1) * (product of the strides before) = 96
    rf, jump = 1, 1
    for k, s in zip(nets.CONV_KERNELS, nets.CONV_STRIDES):
        rf, jump = rf + (k - 1) * jump, jump * s
    assert rf == 96
    # every corner pixel reaches the embedding
    x = jnp.asarray(_pixels(1, seed=3), jnp.float32)
    g = jax.grad(lambda x: jnp.sum(nets.conv_encoder(conv, x)))(x)[0]
    for r, c in ((0, 0), (0, 95), (95, 0), (95, 95)):
        assert float(jnp.max(jnp.abs(g[r, c]))) > 0.0, (r, c)
    with pytest.raises(ValueError, match="too small"):
        nets.conv_output_shape((95, 96, 3), PAPER_CHANNELS)


def test_the_encoder_takes_its_kernels_and_strides_from_the_settings():
    # the MinAtar paper's encoder on a 10 x 10 x 4 grid: 8 x 8 x 16 features; at stride 2, 4 x 4
    assert nets.embedding_size((10, 10, 4), (16,), (3,), (1,)) == 8 * 8 * 16
    assert nets.embedding_size((10, 10, 4), (16,), (3,), (2,)) == 4 * 4 * 16
    conv = nets.init_conv(jax.random.PRNGKey(0), 4, (16,), (3,))
    assert conv[0]["w"].shape == (3, 3, 4, 16)
    px = _pixels(3, shape=(10, 10, 4))
    for s, side in ((1, 8), (2, 4)):
        out = nets.conv_encoder(conv, jnp.asarray(px), (s,))
        assert out.shape == (3, side * side * 16)
        # the numpy host encoder (the runtime's) strides alike
        np.testing.assert_allclose(nets.conv_encoder_numpy(jax.device_get(conv), px, (s,)),
                                   np.asarray(out), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="1 conv layers but 6 strides"):
        nets.conv_encoder(conv, jnp.asarray(px), nets.CONV_STRIDES)


def test_uint8_pixels_are_scaled_inside_and_numpy_host_encoder_agrees():
    conv = nets.init_conv(jax.random.PRNGKey(1), 3, PAPER_CHANNELS)
    px = _pixels(3, seed=1)
    from_uint8 = np.asarray(nets.conv_encoder(conv, jnp.asarray(px)))
    from_float = np.asarray(nets.conv_encoder(conv, jnp.asarray(px, jnp.float32)))
    np.testing.assert_array_equal(from_uint8, from_float)
    # the first layer sees pixels / 255: one layer by hand
    w, b = np.asarray(conv[0]["w"]), np.asarray(conv[0]["b"])
    patch = px[0, 2:6, 4:8, :].astype(np.float32) / 255.0  # output (1, 2): rows 2..5, cols 4..7
    by_hand = np.maximum(np.einsum("hwc,hwco->o", patch, w) + b, 0.0)
    first = jax.nn.relu(jax.lax.conv_general_dilated(
        jnp.asarray(px, jnp.float32) / 255.0, conv[0]["w"], (2, 2), "VALID",
        dimension_numbers=("NHWC", "HWIO", "NHWC")) + conv[0]["b"])
    np.testing.assert_allclose(np.asarray(first)[0, 1, 2], by_hand, rtol=1e-5, atol=1e-6)
    host = nets.conv_encoder_numpy(jax.device_get(conv), px)
    np.testing.assert_allclose(host, from_uint8, rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_the_two_encoder_formulations_agree_in_value_and_gradient():
    conv = nets.init_conv(jax.random.PRNGKey(4), 3, PAPER_CHANNELS)
    px = jnp.asarray(_pixels(4, seed=4))
    a = nets.conv_encoder(conv, px, trained=False)
    b = nets.conv_encoder(conv, px, trained=True)
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)
    ga = jax.grad(lambda c: jnp.sum(nets.conv_encoder(c, px, trained=False) ** 2))(conv)
    gb = jax.grad(lambda c: jnp.sum(nets.conv_encoder(c, px, trained=True) ** 2))(conv)
    for x, y in zip(jax.tree_util.tree_leaves(gb), jax.tree_util.tree_leaves(ga)):
        np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-4 * float(jnp.max(jnp.abs(y))))


def _image_algo(name="dsac-t", **settings):
    # a small image through a small encoder of 8 and 16 channels (with 2-4 channels a layer is
    # often dead (ReLU) at initialisation); which gradient trains which encoder does not
    # depend on the encoder's size
    cfg = build_config(algo=name, hidden_sizes=(16,), **SMALL_ENCODER, **settings).algo
    return registry.make_algorithm(name, cfg, SMALL_IMG, -np.ones(2), np.ones(2))


def _image_batch(n=8):
    r = np.random.default_rng(0)
    return Batch(jnp.asarray(_pixels(n, shape=SMALL_IMG)),
                 jnp.asarray(r.uniform(-1, 1, (n, 2)), jnp.float32),
                 jnp.asarray(r.normal(size=n), jnp.float32),
                 jnp.asarray(_pixels(n, 1, shape=SMALL_IMG)), jnp.zeros(n, jnp.float32))


@pytest.mark.slow
def test_the_critic_gradient_trains_the_critic_encoders_and_only_those():
    algo = _image_algo()
    state = algo.init(jax.random.PRNGKey(0))
    assert set(state.actor) == {"conv", "mlp"} and all(set(c) == {"conv", "mlp"} for c in state.critic)
    batch = _image_batch()
    y_q, y_z = algo.targets(state, batch, jax.random.PRNGKey(2))

    def loss(critic):
        q, sigma = nets.critics_apply(critic, batch.obs, batch.action,
                                      strides=SMALL_ENCODER["conv_strides"])
        b = jnp.full((2,), 3.0)
        return algo.critic_surrogate(q, sigma, y_q, y_z, b, jnp.ones(2))

    grads = jax.grad(loss)(state.critic)
    for i in range(2):
        for layer in grads[i]["conv"]:
            assert float(jnp.sum(jnp.abs(layer["w"]))) > 0.0
    new, _ = algo.step(state, batch, phase=1)  # critic step only: the actor is untouched
    for a, b in zip(jax.tree_util.tree_leaves(new.actor), jax.tree_util.tree_leaves(state.actor)):
        np.testing.assert_array_equal(a, b)
    changed = [not np.array_equal(a, b) for a, b in zip(
        jax.tree_util.tree_leaves(new.critic[0]["conv"]),
        jax.tree_util.tree_leaves(state.critic[0]["conv"]))]
    assert all(changed)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["dsac-t", "sac", "td3"])
def test_shared_encoder_is_critic_ones_and_the_actor_gradient_does_not_train_it(name):
    algo = _image_algo(name, encoder="shared")
    state = algo.init(jax.random.PRNGKey(0))
    batch = _image_batch()
    for phase in (0, 1, 0):
        state, _ = algo.step(state, batch, phase=phase)
        for a, c in zip(jax.tree_util.tree_leaves(state.actor["conv"]),
                        jax.tree_util.tree_leaves(state.critic[0]["conv"])):
            np.testing.assert_array_equal(a, c)
    # the actor's loss gives its (shared) encoder no gradient, its MLP one
    obs = batch.obs

    def actor_loss(actor):
        a = algo.act(algo.actor_in_loss(actor), obs, jax.random.PRNGKey(0), True)
        return jnp.sum(a ** 2)

    g = jax.grad(actor_loss)(state.actor)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree_util.tree_leaves(g["conv"]))
    assert any(float(jnp.max(jnp.abs(x))) > 0.0 for x in jax.tree_util.tree_leaves(g["mlp"]))


def test_what_takes_images_and_what_refuses_them():
    box = gym.spaces.Box(-1, 1, (2,), np.float32)
    spec = env_spec("x", gym.spaces.Box(0, 255, IMG, np.uint8), box)
    assert spec.obs_shape == IMG
    with pytest.raises(EnvError, match="uint8"):
        env_spec("x", gym.spaces.Box(0, 1, IMG, np.float32), box)
    with pytest.raises(EnvError, match="flat vectors or"):
        env_spec("x", gym.spaces.Box(0, 1, (4, 4), np.float32), box)
    for name in ("ppo", "trpo", "rac-sac"):
        cfg = build_config(algo=name).algo
        with pytest.raises(ConfigError, match="flat observations"):
            check_for_observations(name, cfg, IMG)
        assert not registry.get(name).images
    with pytest.raises(ConfigError, match="apply to image observations"):
        check_for_observations("dsac-t", build_config(encoder="shared").algo, 3)
    with pytest.raises(ConfigError, match="too small.*at least 96x96"):
        check_for_observations("dsac-t", build_config().algo, (64, 64, 3))
    with pytest.raises(ConfigError, match="conv_kernels has 6 values but conv_channels 2"):
        build_config(conv_channels=(8, 16))
    with pytest.raises(ConfigError, match="conv_strides must be positive"):
        build_config(conv_channels=(16,), conv_kernels=(3,), conv_strides=(0,))
    small = build_config(conv_channels=(16,), conv_kernels=(3,), conv_strides=(1,)).algo
    check_for_observations("dsac-t", small, (10, 10, 4))  # MinAtar's grid and encoder
    with pytest.raises(ConfigError, match="smaller encoder"):
        check_for_observations("dsac-t", build_config().algo, (10, 10, 4))
    with pytest.raises(ConfigError, match="conv_kernels / conv_strides apply to image"):
        check_for_observations("dsac-t", small, 400)
    with pytest.raises(ConfigError, match="actor_norm batchrenorm takes flat"):
        check_for_observations("dsac-t", build_config(actor_norm="batchrenorm").algo, IMG)


def test_conv_flops_are_counted_from_the_layer_shapes():
    # by hand: 2 * output elements * kernel area * input channels, per layer, one image
    per_image = 2 * (47 * 47 * 8 * 16 * 3 + 23 * 23 * 16 * 9 * 8 + 11 * 11 * 32 * 9 * 16
                     + 5 * 5 * 64 * 9 * 32 + 3 * 3 * 128 * 9 * 64 + 1 * 1 * 256 * 9 * 128)
    first = 2 * 47 * 47 * 8 * 16 * 3
    cfg = build_config().algo
    flat = flops_per_iteration(cfg, 256, 2, 1)  # the same MLPs on a 256-d input
    img = flops_per_iteration(cfg, IMG, 2, 1)
    conv_b = 2 * per_image - first
    # critic step: 3 target/online forwards of 2 critics + the target actor's encoder, and
    # the critics' encoder backward; the MLP's first layer needs input gradients (2 critics)
    a_first, c_first = 2 * 256 * 256, 2 * 258 * 256
    assert img["critic_step"] - flat["critic_step"] == 5 * per_image + 2 * conv_b + 2 * c_first
    assert img["actor_step"] - flat["actor_step"] == 3 * per_image + conv_b + a_first
    shared = flops_per_iteration(build_config(encoder="shared").algo, IMG, 2, 1)
    assert shared["actor_step"] == flat["actor_step"] + 3 * per_image


# --- the frame-once buffer ---------------------------------------------------------------------

def _fill_both(env_id, num_envs, capacity, chunks, restart_at=None):
    sampler = VectorSampler([lambda: gym.make(env_id) for _ in range(num_envs)], 3, env_id,
                            obs_shape=IMG)
    spec = {"obs": (IMG, np.uint8), "action": ((1,), np.float32), "reward": ((), np.float32),
            "next_obs": (IMG, np.uint8), "terminated": ((), np.float32)}
    plain, frames = ReplayBuffer(capacity, spec, initial_capacity=16), \
        FrameReplayBuffer(capacity, spec, stride=num_envs, initial_capacity=16)
    rng = np.random.default_rng(0)
    for i, steps in enumerate(chunks):
        if i == restart_at:
            sampler.restart(99)  # episodes cut without an episode end
        data = sampler.collect(steps, lambda o: rng.uniform(-1, 1, (len(o), 1)))
        plain.add(data)
        frames.add(data)
    return plain, frames


@pytest.mark.parametrize("env_id,num_envs", [("dsact-test/PixelPointTerminating-v0", 1),
                                             ("dsact-test/PixelPoint-v0", 2),
                                             ("dsact-test/PixelPointTerminating-v0", 3)])
def test_next_frames_are_what_the_env_returned_across_ends_restarts_and_wrap_around(env_id, num_envs):
    # capacity 97 is no multiple of the stride; 230 steps per env wrap the ring twice
    plain, frames = _fill_both(env_id, num_envs, 97 * num_envs - 1, [7, 1, 30, 13, 40, 59, 80],
                               restart_at=3)
    assert frames.size == plain.size and frames.pos == plain.pos
    idx = np.arange(frames.size)
    np.testing.assert_array_equal(frames._next_frames(idx), plain._data["next_obs"][idx])
    a = frames.sample(np.random.default_rng(5), 64)
    b = plain.sample(np.random.default_rng(5), 64)
    for k in b:
        np.testing.assert_array_equal(a[k], b[k])


def test_each_frame_is_stored_about_once():
    plain, frames = _fill_both("dsact-test/PixelPoint-v0", 1, 400, [100] * 5)
    # 40-step episodes: one pooled final frame per episode, plus the newest step's
    assert frames.pool_frames <= 400 // 40 + 2
    assert frames.nbytes < 0.56 * plain.nbytes
    full = replay_memory_bytes(200_000, IMG, np.uint8, 2, frame_once=True)
    assert 5.5e9 < full < 5.6e9  # the paper's CarRacing buffer: about 5.5 GB, not 11
    assert replay_memory_bytes(200_000, IMG, np.uint8, 2, frame_once=False) > 2 * full - 1e7


def test_frame_buffer_checkpoint_round_trip():
    _, frames = _fill_both("dsact-test/PixelPointTerminating-v0", 2, 150, [30, 50, 20])
    state = frames.state_dict()
    again = FrameReplayBuffer(150, frames.spec, stride=2)
    again.load_state_dict({k: np.array(v) for k, v in state.items()})
    a, b = frames.sample(np.random.default_rng(1), 100), again.sample(np.random.default_rng(1), 100)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # and both keep going identically
    more = _fill_both("dsact-test/PixelPointTerminating-v0", 2, 150, [9])[1]
    batch = {k: v[: more.size] for k, v in more._ring._data.items()}
    batch["next_obs"] = more._next_frames(np.arange(more.size))
    frames.add(batch)
    again.add(batch)
    idx = np.arange(frames.size)
    np.testing.assert_array_equal(frames._next_frames(idx), again._next_frames(idx))
    with pytest.raises(ValueError, match="envs"):
        FrameReplayBuffer(150, frames.spec, stride=3).load_state_dict(state)


# --- CarRacing's two actions -------------------------------------------------------------------

def test_car_racing_two_actions_reach_gymnasiums_three():
    cases = {(0.3, 0.5): (0.3, 0.5, 0.0), (-1.0, -0.7): (-1.0, 0.0, 0.7), (0.0, 0.0): (0, 0, 0),
             (2.0, 3.0): (1.0, 1.0, 0.0), (-0.2, -5.0): (-0.2, 0.0, 1.0)}
    for two, three in cases.items():
        np.testing.assert_allclose(car_racing_actions(np.array(two)), three, rtol=1e-6)
    env = make_env("dsact/CarRacing-2action-v3")
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert env.observation_space.shape == IMG and env.observation_space.dtype == np.uint8
    inner = env.unwrapped
    seen = []
    real = inner.step
    inner.step = lambda a: (seen.append(np.array(a)), real(a))[1]
    env.reset(seed=0)
    env.step(np.array([0.25, -0.5], np.float32))
    np.testing.assert_allclose(seen[-1], [0.25, 0.0, 0.5])
    assert isinstance(env.env, PaperCarRacingActions) or any(
        isinstance(w, PaperCarRacingActions) for w in _wrappers(env))
    env.close()


def _wrappers(env):
    while hasattr(env, "env"):
        yield env
        env = env.env


# --- frame skip ----------------------------------------------------------------------------------

def test_action_repeat_holds_the_action_sums_the_rewards_and_stops_at_the_end():
    env = ActionRepeat(make_env("Pendulum-v1"), 3)
    plain = make_env("Pendulum-v1")
    obs, _ = env.reset(seed=4)
    obs_plain, _ = plain.reset(seed=4)
    np.testing.assert_array_equal(obs, obs_plain)
    decisions, total, total_plain = 0, 0.0, 0.0
    actions = np.random.default_rng(0).uniform(-2, 2, (200, 1)).astype(np.float32)
    while True:
        a = actions[decisions]
        obs, r, terminated, truncated, _ = env.step(a)
        frame_rewards = []
        for _ in range(3):
            obs_plain, rp, tp, trp, _ = plain.step(a)
            frame_rewards.append(rp)
            if tp or trp:
                break
        decisions += 1
        assert r == pytest.approx(sum(frame_rewards), rel=1e-12)
        np.testing.assert_array_equal(obs, obs_plain)
        total, total_plain = total + r, total_plain + sum(frame_rewards)
        if terminated or truncated:
            break
    assert (terminated, truncated) == (tp, trp) == (False, True)
    assert decisions == 67 and total == pytest.approx(total_plain)  # 200 frames: 66 x 3 + 2
    with pytest.raises(EnvError, match="action_repeat must be a positive integer"):
        ActionRepeat(make_env("Pendulum-v1"), 0)


def test_a_runs_envs_all_repeat_its_actions_and_its_policy_remembers(tmp_path, tiny_hparams, capsys):
    cfg = build_config(env_id="Pendulum-v1", action_repeat=2, iterations=10, seed=1,
                       **tiny_hparams)
    assert isinstance(make_run_env(cfg.run), ActionRepeat)
    assert not isinstance(make_run_env(build_config(env_id="Pendulum-v1").run), ActionRepeat)
    t = Trainer(cfg, tmp_path / "run")
    logged = []
    pop = t.sampler.pop_episode_returns
    t.sampler.pop_episode_returns = lambda: (lambda r: (logged.extend(r), r)[1])(pop())
    t.run(10)
    assert isinstance(t.sampler.env, ActionRepeat) and t.sampler.env.repeat == 2
    assert all(isinstance(e, ActionRepeat) for e in t.evaluator.envs)
    # Pendulum's 200 frames are 100 decisions: the warm-up's 200 steps and the training's
    # 200 finish 4 episodes (without the repeat: 2)
    assert t.env_steps == 400 and len(logged) == 4
    t.close()
    act, meta = load_policy(tmp_path / "run" / "policy_final.msgpack")
    assert meta["config"]["run"]["action_repeat"] == 2
    # dsact eval plays the policy with the run's repeat: the returns of 2-frame decisions
    assert cli_main(["eval", str(tmp_path / "run"), "--episodes", "2", "--seed", "5", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["returns"]
    want = Evaluator([lambda: make_env("Pendulum-v1", action_repeat=2) for _ in range(2)], 2, 5,
                     "Pendulum-v1").run(act)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    with pytest.raises(ConfigError, match="action_repeat must be a positive integer"):
        build_config(action_repeat=0)
    with pytest.raises(ConfigError, match="apply to env ids"):
        Trainer(build_config(action_repeat=2, **tiny_hparams), tmp_path / "inst",
                env=make_env("Pendulum-v1"))


class _ScriptedRewards(gym.Env):
    """Rewards from a list, one per step; never ends by itself."""
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, rewards):
        self.rewards, self.t = list(rewards), 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), self.rewards[self.t - 1], False, False, {}


def test_an_episode_ends_after_so_many_frames_without_a_positive_reward():
    # CarRacing's pattern: -0.1 a frame, a tile now and then
    rewards = [-0.1] * 7 + [3.2] + [-0.1] * 9 + [0.0] * 5
    env = EndWithoutReward(_ScriptedRewards(rewards), 10)
    env.reset()
    ends = [env.step(np.zeros(1, np.float32)) for _ in range(18)]
    flags = [e[2] for e in ends]
    # 7 frames, a tile (count restarts), then the 10th frame without reward ends it: step 18
    assert flags == [False] * 17 + [True] and ends[-1][4]["ended_without_reward"]
    env.reset()  # the count starts over with the episode
    assert not any(env.step(np.zeros(1, np.float32))[2] for _ in range(9))
    # inside an action repeat it counts frames, not decisions
    env = ActionRepeat(EndWithoutReward(_ScriptedRewards([-0.1] * 20), 10), 4)
    env.reset()
    assert [env.step(np.zeros(1, np.float32))[2] for _ in range(3)] == [False, False, True]
    with pytest.raises(EnvError, match="end_without_reward must be a positive"):
        EndWithoutReward(_ScriptedRewards([]), 0)


def test_frames_are_stacked_oldest_first_and_gray_is_the_luminance():
    env = StackFrames(PixelPointEnv(), 3, grayscale=True)
    assert env.observation_space == gym.spaces.Box(0, 255, (96, 96, 3), np.uint8)
    gray = lambda img: np.rint(img.astype(np.float32) @ np.array([0.299, 0.587, 0.114],
                                                                 np.float32)).astype(np.uint8)
    obs, _ = env.reset(seed=0)
    inner = env.unwrapped
    first = gray(PixelPointEnv.render_state(inner.x, 0))
    assert obs.dtype == np.uint8 and all((obs[..., k] == first).all() for k in range(3))
    assert first.max() == 76  # the red column alone: rint(0.299 * 255)
    seen = [first] * 3
    for _ in range(4):
        obs, *_ = env.step(np.ones(1, np.float32))
        seen.append(gray(PixelPointEnv.render_state(inner.x, inner.t)))
        np.testing.assert_array_equal(obs, np.stack(seen[-3:], axis=-1))
    rgb = StackFrames(PixelPointEnv(), 2)
    assert rgb.observation_space.shape == (96, 96, 6)
    obs, _ = rgb.reset(seed=0)
    np.testing.assert_array_equal(obs[..., :3], obs[..., 3:])
    with pytest.raises(EnvError, match="uint8 images"):
        StackFrames(make_env("Pendulum-v1"), 2)


@pytest.mark.slow
def test_pixel_training_on_stacked_gray_frames(tmp_path):
    cfg = build_config(algo="dsac-t", iterations=12, frame_stack=2, grayscale=True,
                       action_repeat=2, end_without_reward=3,
                       **{**SMALL_PIXEL_HP, "checkpoint_every": 0})
    t = Trainer(cfg, tmp_path / "run")
    t.run(12)
    assert t.spec.obs_shape == (24, 24, 2)
    assert np.isfinite(t.history[-1]["eval_return_mean"])
    batch = t.buffer.sample(np.random.default_rng(0), 8)
    assert batch["obs"].shape == (8, 24, 24, 2) and batch["obs"].dtype == np.uint8
    t.close()


# --- EnvPool -----------------------------------------------------------------------------------

def _need_envpool():
    pytest.importorskip("envpool", reason="pip install 'dsact[envpool]'")


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "Hopper-v4", "HalfCheetah-v4", "Humanoid-v4",
                                    "dsact/Ant-v4-contact", "BipedalWalker-v3",
                                    "dsact/CarRacing-2action-v3"])
def test_envpool_backend_has_gymnasiums_spaces_and_limits(env_id):
    _need_envpool()
    g, e = make_env(env_id), make_env(env_id, "envpool")
    assert e.observation_space == g.observation_space
    assert e.action_space == g.action_space
    assert e.spec.max_episode_steps == g.spec.max_episode_steps
    obs, _ = e.reset(seed=1)
    assert obs.shape == g.observation_space.shape and obs.dtype == g.observation_space.dtype
    again, _ = make_env(env_id, "envpool").reset(seed=1)
    np.testing.assert_array_equal(obs, again)  # a seed fixes the episode
    g.close()
    e.close()


@pytest.mark.parametrize("backend", ["gymnasium", "envpool"])
def test_time_limit_is_a_truncation_and_a_fall_a_termination(backend):
    if backend == "envpool":
        _need_envpool()
    env = make_env("Pendulum-v1", backend)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[2:4] for _ in range(200)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    env = make_env("Hopper-v4", backend)  # falls under full-torque actions within 1000 steps
    env.reset(seed=0)
    for t in range(1000):
        _, _, terminated, truncated, _ = env.step(np.ones(3, np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated and t < 999


def test_envpool_backend_trains_and_refuses_cleanly(tmp_path, tiny_hparams):
    _need_envpool()
    cfg = build_config(env_id="Pendulum-v1", env_backend="envpool", iterations=20, seed=1,
                       **tiny_hparams)
    t = Trainer(cfg, tmp_path / "run")
    t.run(20)
    assert t.history[-1]["iteration"] == 20 and np.isfinite(t.history[-1]["eval_return_mean"])
    t.close()
    with pytest.raises(EnvError, match="EnvPool has no task"):
        make_env("dsact-test/Point-v0", "envpool")


# --- the whole path ----------------------------------------------------------------------------

PIXEL_HP = dict(env_id="dsact-test/PixelPointTerminating-v0", hidden_sizes=(16,),
                conv_channels=TINY_CHANNELS, batch_size=16, warmup=64, eval_every=10,
                eval_episodes=2, checkpoint_every=10, buffer_size=300, progress=False,
                tensorboard=False, seed=2)
#: The same on a 24 x 24 image through a two-layer encoder.
SMALL_PIXEL_HP = {**PIXEL_HP, "env_id": "dsact-test/SmallPixelPointTerminating-v0",
                  **SMALL_ENCODER}


@pytest.mark.slow
@pytest.mark.parametrize("algo, hp", [("dsac-t", PIXEL_HP), ("td3", SMALL_PIXEL_HP)],
                         ids=["dsac-t-paper-encoder", "td3-small-encoder"])
def test_pixel_training_runs_checkpoints_and_resumes_exactly(tmp_path, algo, hp, capsys):
    straight = Trainer(build_config(algo=algo, iterations=30, **hp), tmp_path / "a")
    straight.run(30)
    straight.close()
    assert "each frame stored once" in capsys.readouterr().err
    stopped = Trainer(build_config(algo=algo, iterations=30, **hp), tmp_path / "b")
    stopped.run(30, callback=lambda info: info["iteration"] < 15)
    stopped.close()
    assert [p.name for p in list_checkpoints(tmp_path / "b")] == ["ckpt_000000010.msgpack"]
    resumed = resume_run(tmp_path / "b")
    assert isinstance(resumed.buffer, FrameReplayBuffer)
    resumed.run(30)
    shape = resumed.spec.obs_shape
    obs = np.stack([PixelPointEnv.render_state(x, 3, shape[0]) for x in (-1.0, 0.0, 1.5)])
    want = resumed.predict(obs)
    resumed.close()
    assert progress_rows(tmp_path / "b" / "progress.csv") == progress_rows(tmp_path / "a" / "progress.csv")
    policy, meta = load_policy(tmp_path / "b" / "policy_final.msgpack")
    assert meta["env"]["obs_shape"] == list(shape)
    np.testing.assert_allclose(policy(obs), want, atol=1e-6)


def test_the_trainer_checks_the_config_against_the_env_before_the_run_dir(tmp_path):
    cfg = build_config(iterations=10, **{**PIXEL_HP, "obs_norm": True})  # valid without an env
    with pytest.raises(ConfigError, match="obs_norm normalises flat observations"):
        Trainer(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_buffer_that_does_not_fit_is_refused_before_training(tmp_path, monkeypatch):
    from dsact.training import components
    monkeypatch.setattr(components, "available_memory_bytes", lambda: 2**30)
    cfg = build_config(iterations=10, **{**PIXEL_HP, "buffer_size": 200_000})
    with pytest.raises(ConfigError, match=r"needs 5\.\d GiB.*lower --buffer-size"):
        Trainer(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists() or not list((tmp_path / "run").iterdir())


def test_car_racing_task_defaults_are_the_official_scripts():
    cfg = build_config(env_id="CarRacing")
    assert cfg.run.env_id == "dsact/CarRacing-2action-v3"
    assert (cfg.run.buffer_size, cfg.run.samples_per_iteration, cfg.run.iterations) == \
        (200_000, 8, 500_000)
    assert cfg.algo.encoder == "separate" and cfg.algo.conv_channels == PAPER_CHANNELS


def test_pixel_point_env_renders_its_state():
    env = PixelPointEnv()
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, PixelPointEnv.render_state(env.x, 0))


def test_fast_on_images_renormalises_the_conv_features_of_both_halves_and_shares_the_encoder():
    """``fast`` on pixels (batch renormalisation, no target networks): the critic's first
    layer renormalises the conv encoder's features of the joint batch [s; s'], and its new
    running mean is m mu + (1 - m) mean(features) (networks.batch_renorm); with ``encoder
    shared`` and no target networks the actor acts with critic 1's encoder after an update."""
    cfg = build_config(algo="dsac-t", protocol="fast", hidden_sizes=(8, 8), encoder="shared",
                       conv_channels=(4,), conv_kernels=(3,), conv_strides=(1,)).algo
    algo = registry.make_algorithm("dsac-t", cfg, (6, 6, 2), None, None, n_actions=3)
    state = algo.init(jax.random.PRNGKey(0))
    r = np.random.default_rng(0)
    obs = r.integers(0, 256, (4, 6, 6, 2)).astype(np.uint8)
    next_obs = r.integers(0, 256, (4, 6, 6, 2)).astype(np.uint8)
    batch = Batch(jnp.asarray(obs), jnp.asarray([[0.0], [1.0], [2.0], [1.0]]),
               jnp.zeros(4), jnp.asarray(next_obs), jnp.zeros(4))
    *_, running = algo.critic_values(state, state.critic, batch, jax.random.PRNGKey(1))
    m = cfg.renorm_momentum
    for critic, new in zip(state.critic, running):
        feats = np.asarray(nets.conv_encoder(critic["conv"], jnp.concatenate(
            [jnp.asarray(obs), jnp.asarray(next_obs)]), (1,)), np.float64)
        old = np.asarray(critic["mlp"][0]["in_mean"], np.float64)
        got = np.asarray(new[0]["in_mean"], np.float64)
        np.testing.assert_allclose(got, m * old + (1 - m) * feats.mean(0),
                                   rtol=1e-5, atol=1e-5)
        assert not np.allclose(feats[:4].mean(0), feats.mean(0))  # the halves differ
    stepped, _ = algo.step(state, batch, phase=0)
    assert getattr(stepped, "actor_target", None) is None  # no target networks
    jax.tree_util.tree_map(np.testing.assert_array_equal, stepped.actor["conv"],
                           stepped.critic[0]["conv"])
    assert not all(np.array_equal(a, b) for a, b in zip(
        jax.tree_util.tree_leaves(stepped.critic[0]["conv"]),
        jax.tree_util.tree_leaves(state.critic[0]["conv"])))  # the critic's step trained it
