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


def _estimator(offsets_s: dict, t0: float = 100.0, rounds: int = 8, seed: int = 2) -> ClockOffsetEstimator:
    rng = np.random.default_rng(seed)
    est = ClockOffsetEstimator(0)
    for k in range(rounds):
        for peer, off in offsets_s.items():
            exchange(est, peer, off, t0 + 0.5 * k, rng)
    return est


def test_a_clock_off_against_most_peers_is_this_daemons_own():
    est = _estimator({1: -1.0, 2: -1.0, 3: -0.99})  # every peer reads 1 s behind: this clock is 1 s ahead
    v = est.skew(104.0, 0.020)
    assert v.own_offset_s is not None and abs(v.own_offset_s - 1.0) < 0.01 and not v.skewed_peers
    assert abs(v.correction_s(2) + 1.0) < 0.01  # every peer's stamps are read on this clock
    assert est.bound_s(104.0, v) < 0.03 < est.bound_s(104.0)


def test_one_peer_off_is_that_peer_and_only_its_stamps_are_corrected():
    est = _estimator({1: 0.002, 2: 0.3, 3: -0.001})
    v = est.skew(104.0, 0.020)
    assert v.own_offset_s is None and v.skewed_peers == {2}
    assert abs(v.correction_s(2) - 0.3) < 0.01 and v.correction_s(1) == 0.0 == v.correction_s(3)


def test_with_one_or_two_peers_a_clock_off_is_blamed_on_the_peer():
    """Alone with one peer, or one of two off, nobody can tell whose clock moved: the peer gets full
    responsibility (each side treats the other so), and this daemon never decides to land on it."""
    for offsets in ({1: 0.5}, {1: 0.5, 2: 0.0}):
        v = _estimator(offsets).skew(104.0, 0.020)
        assert v.own_offset_s is None and v.skewed_peers == {1}


def test_offsets_within_the_limit_are_bounded_not_compensated():
    v = _estimator({1: 0.01, 2: -0.012}).skew(104.0, 0.020)
    assert v.own_offset_s is None and not v.skewed_peers and v.correction_s(1) == 0.0


def test_a_clock_step_shows_at_the_next_pong_not_after_the_window():
    rng = np.random.default_rng(4)
    est = ClockOffsetEstimator(0)
    for k in range(10):
        exchange(est, 1, 0.0, 100.0 + 0.5 * k, rng)
    exchange(est, 1, 1.0, 105.0, rng)  # its clock stepped 1 s ahead
    assert abs(est.best(1, 105.1).offset_s - 1.0) < 0.01  # the pre-step samples (lower rtt or not) are gone


def test_the_per_tick_verdict_is_kept_only_while_nothing_it_rests_on_changed():
    """skew() runs every control tick and is kept between samples; a kept verdict must equal a fresh one: after a
    new sample, once a peer's best sample ages out, for another limit, and when time runs backwards."""
    rng = np.random.default_rng(3)
    est = ClockOffsetEstimator(0, max_age_s=5.0)
    for k in range(6):
        exchange(est, 1, 0.300, 100.0 + 0.5 * k, rng)  # one peer 0.3 s off: it is the odd one
    fresh = ClockOffsetEstimator(0, max_age_s=5.0)
    fresh._samples = est._samples  # the same samples, never asked before: what a kept verdict must equal

    def same(now, limit=0.020):
        v = est.skew(now, limit)
        fresh._skew_memo = None
        assert v == fresh.skew(now, limit), now
        return v

    assert 1 in same(103.0).skewed_peers
    assert same(103.5) is est.skew(103.6, 0.020)  # kept: nothing changed
    assert not same(103.6, limit=0.5).skewed_peers  # another limit: recomputed
    exchange(est, 1, 0.0, 104.0, rng)  # the peer's clock stepped back into line: its next pong shows it
    assert not same(104.1).skewed_peers
    assert same(200.0).offsets_s == {}  # every sample aged out
    same(50.0)  # time ran backwards (a clock step): recomputed, and same() holds it to a fresh verdict
