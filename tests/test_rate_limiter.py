"""The rate limiter of ``--sampler ray-async`` (dsact.sampling.rate_limiter), driven by a fake learner
and fake samplers of different speeds on a simulated clock: the bound (R) holds at every
tick, the slower side sets the pace, the faster one waits, and the run's ratio is the
configured one within the tolerance. No Ray."""

import pytest

from dsact.config import ConfigError, build_config
from dsact.sampling.rate_limiter import RateLimiter


def simulate(u, s, tolerance, learner_ms, sampler_ms, chunk, ticks=20_000, depth=2):
    """Tick by tick (1 ms): samplers finish and insert chunks, are handed new ones up to
    ``depth`` queued while the limiter allows, and the learner runs ``u`` updates (one
    iteration) whenever it is free and allowed. Returns the limiter, the largest |lead| seen
    and the ticks each side spent waiting on the limiter."""
    lim = RateLimiter(u, s, tolerance)
    queues = [[] for _ in sampler_ms]  # finish times of each sampler's queued chunks
    learner_free, worst, waited = 0, 0.0, {"learner": 0, "samplers": 0}
    for t in range(ticks):
        for q in queues:
            while q and q[0] <= t:
                q.pop(0)
                lim.insert(chunk)
        in_flight = chunk * sum(len(q) for q in queues)
        for q, ms in zip(queues, sampler_ms):
            if not q and not lim.can_insert(chunk, in_flight):
                waited["samplers"] += 1
            while len(q) < depth and lim.can_insert(chunk, in_flight):
                q.append(max([t] + q) + ms)
                in_flight += chunk
        if t >= learner_free:
            if lim.can_update(u):
                lim.updated(u)
                learner_free = t + learner_ms
            else:
                waited["learner"] += 1
        worst = max(worst, abs(lim.lead()))
        # (R), exactly: |N/U - E/S| <= tolerance, with what is in flight counted for E's side
        assert abs(lim.lead()) <= tolerance
        assert lim.s * lim.updates - lim.u * (lim.inserted + in_flight) >= -tolerance * u * s
    return lim, worst, waited


@pytest.mark.parametrize("u, s, chunk", [(1, 20, 10), (1, 1, 1), (2, 8, 4)])
def test_a_fast_learner_waits_for_the_samplers_and_the_ratio_holds(u, s, chunk):
    lim, worst, waited = simulate(u, s, 2, learner_ms=1, sampler_ms=[7, 13, 29], chunk=chunk)
    assert waited["learner"] > 0.5 * 20_000  # the samplers set the pace
    assert lim.inserted > 1000
    assert abs(lim.updates / lim.inserted - u / s) <= 2 * u / lim.inserted + 1e-12
    assert worst > 1  # it does use its slack


@pytest.mark.parametrize("u, s, chunk", [(1, 20, 10), (1, 1, 1)])
def test_fast_samplers_wait_for_a_slow_learner(u, s, chunk):
    lim, _, waited = simulate(u, s, 2, learner_ms=25, sampler_ms=[1, 2, 5], chunk=chunk)
    assert waited["samplers"] > 0.5 * 20_000 and waited["learner"] == 0
    # the learner's pace: 20,000 / 25 iterations; the samplers no more than 2 ahead of it
    assert lim.updates == u * (20_000 // 25)
    assert abs(lim.inserted / s - lim.updates / u) <= 2


def test_the_tightest_tolerance_still_lets_both_sides_go_on():
    # tolerance 1 with chunks of a whole iteration: the case the >= 1 rule exists for
    lim, _, _ = simulate(1, 20, 1, learner_ms=3, sampler_ms=[5], chunk=20, ticks=5000)
    assert lim.updates > 500 and lim.inserted > 500 * 20 - 20


def test_counts_round_trip_and_bad_settings_are_refused():
    lim = RateLimiter(1, 20, 3)
    lim.insert(400)
    lim.updated(17)
    assert lim.lead() == pytest.approx(17 - 400 / 20)
    assert lim.measured_ratio() == pytest.approx(17 / 400)
    other = RateLimiter(1, 20, 3)
    other.load_state_dict(lim.state_dict())
    assert (other.updates, other.inserted) == (17, 400)
    assert not other.can_insert(20, in_flight=20 * 3)  # would put the data > 3 ahead
    assert RateLimiter(1, 20).measured_ratio() != RateLimiter(1, 20).measured_ratio()  # nan
    with pytest.raises(ValueError, match="at least 1 iteration"):
        RateLimiter(1, 20, 0)


@pytest.mark.parametrize("kw, match", [
    (dict(ratio_tolerance=3), "ratio_tolerance is read only with --sampler ray-async"),
    (dict(sampler="ray", num_samplers=2, ratio_tolerance=3), "read only with --sampler ray-async"),
    (dict(sampler="ray-async", ratio_tolerance=0), "ratio_tolerance must be at least 1"),
    (dict(sampler_resource="gpu_box"), "sampler_resource is read only with --sampler ray"),
    (dict(sampler="ray-async", host_acting=False), "ray-async acts with the numpy policy"),
    (dict(sampler="ray-async", num_envs=2, num_samplers=4), "must be a multiple of num_samplers"),
])
def test_async_settings_that_cannot_work_are_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        build_config(env_id="Pendulum-v1", **kw)
