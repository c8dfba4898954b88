import numpy as np
import pytest

from dsact.sampling.replay import ReplayBuffer


def _buf(capacity, initial=2):
    return ReplayBuffer(capacity, {"obs": ((3,), np.uint8), "reward": ((), np.float64)},
                        initial_capacity=initial)


def test_wraps_around_and_keeps_newest():
    buf = _buf(5)
    for start in (0, 3, 6):
        buf.add({"obs": np.full((3, 3), start, np.uint8) + np.arange(3)[:, None].astype(np.uint8),
                 "reward": np.arange(start, start + 3, dtype=np.float64)})
    assert len(buf) == 5 and buf.total_added == 9
    stored = sorted(buf.state_dict()["data/reward"].tolist())
    assert stored == [4.0, 5.0, 6.0, 7.0, 8.0]  # 0..3 overwritten


def test_samples_only_filled_slots():
    buf = _buf(1000, initial=1000)
    buf.add({"obs": np.ones((7, 3), np.uint8), "reward": np.arange(1, 8, dtype=np.float64)})
    s = buf.sample(np.random.default_rng(0), 5000)
    assert set(s["reward"].tolist()) == set(range(1, 8))  # never an empty (zero) slot


def test_dtypes_preserved_uint8_and_floats_as_float32():
    buf = _buf(10)
    buf.add({"obs": np.full((2, 3), 255, np.uint8), "reward": np.zeros(2)})
    s = buf.sample(np.random.default_rng(0), 4)
    assert s["obs"].dtype == np.uint8 and s["obs"].max() == 255
    assert s["reward"].dtype == np.float32


def test_memory_grows_with_content():
    buf = ReplayBuffer(1_000_000, {"obs": ((376,), np.float32)}, initial_capacity=1024)
    buf.add({"obs": np.zeros((10, 376), np.float32)})
    assert buf._data["obs"].shape[0] == 1024  # not 1e6 slots up front
    buf.add({"obs": np.zeros((3000, 376), np.float32)})
    assert 3010 <= buf._data["obs"].shape[0] <= 4096
    assert buf.nbytes == 3010 * 376 * 4


def test_state_dict_round_trip():
    buf = _buf(4)
    buf.add({"obs": np.arange(18, dtype=np.uint8).reshape(6, 3), "reward": np.arange(6.0)})
    other = _buf(4)
    other.load_state_dict(buf.state_dict())
    assert other.pos == buf.pos and len(other) == 4
    a, b = buf.sample(np.random.default_rng(1), 8), other.sample(np.random.default_rng(1), 8)
    np.testing.assert_array_equal(a["obs"], b["obs"])


def test_empty_sample_raises():
    with pytest.raises(ValueError, match="empty"):
        _buf(3).sample(np.random.default_rng(0), 1)
