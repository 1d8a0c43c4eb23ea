import numpy as np

from agent.clock import ClockOffsetEstimator


def exchange(est, peer_id, offset_s, t, rng):
    """A at t pings B whose clock runs offset_s ahead; random one-way delays."""
    ping = est.ping(peer_id, t)
    # loopback-like one-way delays, with occasional 30 ms queueing spikes on either leg
    d1, d2 = rng.uniform(0.0003, 0.004, 2) + (rng.random(2) < 0.2) * 0.03
    turn = rng.uniform(0, 0.002)
    t2 = t + d1 + offset_s
    pong = ClockOffsetEstimator.answer(peer_id, ping, t2, t2 + turn)
    return est.on_pong(pong, t + d1 + turn + d2)


def test_injected_offset_is_measured_within_5_ms():
    rng = np.random.default_rng(0)
    est = ClockOffsetEstimator(0)
    for k in range(20):
        exchange(est, 1, 0.010, 100.0 + k * 0.5, rng)
        exchange(est, 2, -0.050, 100.0 + k * 0.5, rng)
    now = 110.0
    assert abs(est.best(1, now).offset_s - 0.010) < 0.005
    assert abs(est.best(2, now).offset_s + 0.050) < 0.005
    ok, why = est.takeoff_allowed(now, 0.020)
    assert not ok and "peer 2" in why and "exceeds 20 ms" in why


def test_small_offsets_allow_takeoff_and_stale_samples_expire():
    rng = np.random.default_rng(1)
    est = ClockOffsetEstimator(0, max_age_s=5.0)
    for k in range(10):
        exchange(est, 1, 0.002, k * 0.5, rng)
    assert est.takeoff_allowed(5.0)[0]
    assert est.bound_s(100.0) == 0.0 and est.offsets(100.0) == {}


def test_bogus_pongs_rejected():
    est = ClockOffsetEstimator(0)
    ping = est.ping(1, 10.0)
    bad = ClockOffsetEstimator.answer(1, ping, 10.5, 10.4)  # replied before it received
    assert est.on_pong(bad, 10.6) is None and est.rejected == 1
    other = ClockOffsetEstimator.answer(1, est.ping(1, 10.0), 10.1, 10.1)
    other = other.__class__(**{**other.__dict__, "target_id": 5})
    assert est.on_pong(other, 10.2) is None
