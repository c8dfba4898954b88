"""benchmarks/authors_curve.py: the gym 0.23 interface it gives the authors' code (done and the
time-limit flag, seeding, wrappers) against gymnasium's own env, and its table on made-up
rows."""

import subprocess
import sys

import gymnasium
import numpy as np
import pytest

from conftest import benchmark_script

MODULE, SCRIPT = benchmark_script("authors_curve")
SHIM_MODULES = ("gym", "gym.core", "gym.wrappers", "gym.wrappers.time_limit",
                MODULE.ENV_MODULE + "_data")


@pytest.fixture
def gym():
    saved = {name: sys.modules.get(name) for name in SHIM_MODULES}
    yield MODULE.install_gym_shim("Pendulum-v1")
    for name, module in saved.items():
        if module is None:
            sys.modules.pop(name, None)
        else:
            sys.modules[name] = module


def test_an_episode_cut_by_the_time_limit_is_done_and_flagged_truncated(gym):
    env = sys.modules[MODULE.ENV_MODULE + "_data"].env_creator()
    env.seed(3)
    obs, _ = env.reset()
    reference, _ = gymnasium.make("Pendulum-v1").reset(seed=3)
    np.testing.assert_array_equal(obs, reference)  # seed() applies to the next reset
    steps, done = 0, False
    while not done:
        out = env.step(np.zeros(1, np.float32))
        assert len(out) == 4  # gym 0.23: obs, reward, done, info
        _, reward, done, info = out
        steps += 1
        assert info.get("TimeLimit.truncated", False) == (steps == 200)
    assert steps == 200 and isinstance(reward, float)
    second, _ = env.reset()
    assert not np.array_equal(second, reference)  # the seed is used once


def test_a_terminated_episode_is_done_without_the_time_limit_flag(gym):
    env = gym.make("InvertedPendulum-v5")
    env.seed(0)
    env.reset()
    for steps in range(1, 1001):
        _, _, done, info = env.step(np.ones(1, np.float32) * 3)
        if done:
            break
    assert done and steps < 1000 and not info.get("TimeLimit.truncated", False)


def test_wrappers_forward_spaces_and_their_time_limit_flags_only_unterminated_ends(gym):
    class Scale(gym.Wrapper):
        def step(self, action):
            obs, reward, done, info = super().step(action)
            return obs, 2 * reward, done, info

    inner = gym.make("Pendulum-v1")
    env = gym.wrappers.time_limit.TimeLimit(Scale(inner), max_episode_steps=5)
    assert env.observation_space == inner.observation_space
    assert env.action_space.shape == (1,)
    env.seed(1)
    env.reset()
    dones = [env.step(np.zeros(1, np.float32))[2] for _ in range(5)]
    assert dones == [False] * 4 + [True]
    env.reset()
    for _ in range(4):
        env.step(np.zeros(1, np.float32))
    _, reward, _, info = env.step(np.zeros(1, np.float32))
    assert info["TimeLimit.truncated"] is True and reward <= 0


def _rows(run, seed, returns, alphas, first=1000, step=1000):
    return [dict(run=run, seed=seed, updates=first + i * step, env_steps=0, eval_return=r,
                 alpha=a) for i, (r, a) in enumerate(zip(returns, alphas))]


def test_the_table_averages_seeds_at_each_point_and_lists_final_and_best():
    rows = (_rows("dsact-defaults", 1, [100, 300, 200], [1.0, 0.8, 0.6])
            + _rows("dsact-defaults", 2, [200, 500, 400], [1.0, 0.6, 0.4])
            + _rows(MODULE.AUTHORS, 1, [50, 9000, 9300], [2.7, 2.0, 1.0], first=1001)
            + _rows(MODULE.AUTHORS, 2, [60, 8000, 9100], [2.7, 1.0, 0.5], first=1001))
    lines = MODULE.summarise(rows, eval_every=1000, every=1)
    header = lines[2]
    assert header.index(MODULE.AUTHORS) < header.index("dsact-defaults")
    assert "| 1,000 | 55 (2.70) | 150 (1.00) |" in lines  # 1,001 updates count as 1,000
    assert "| 2,000 | 8,500 (1.50) | 400 (0.70) |" in lines
    assert "| 3,000 | 9,200 (0.75) | 300 (0.50) |" in lines
    assert "| dsact-defaults | 200 / 300 | 400 / 500 |" in lines
    assert f"| {MODULE.AUTHORS} | 9,300 / 9,300 | 9,100 / 9,100 |" in lines
    # a run stopped early says how far it got, and a point with fewer seeds says how many
    lines = MODULE.summarise(rows[:-1], eval_every=1000, every=1)
    assert f"| {MODULE.AUTHORS} | 9,300 / 9,300 | 8,000 / 8,000 (to 2,001) |" in lines
    assert "| 3,000 | 9,300 (1.00) [1 seed] | 300 (0.50) |" in lines


def test_a_path_that_is_not_the_authors_checkout_is_refused(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--checkout", str(tmp_path),
                          "--authors-python", sys.executable, "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert "is not a checkout of the authors' code" in out.stderr.splitlines()[-1]
