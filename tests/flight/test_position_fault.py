"""Position faults (flight.position_fault): the estimate check finds freezes and jumps, and only those."""

import numpy as np
import pytest

from flight.position_fault import EstimateCheck, GoodSample, PositionFaultConfig, VelocityDescent


def _flight(check, t0=0.0, t1=6.0, rate_hz=30.0, noise_m=0.02, seed=1, twice=True):
    """A vehicle flying circles of 3 m at 2 m/s (1.3 m/s^2), its estimate with white noise, each sample
    arriving twice (LOCAL_POSITION_NED and ODOMETRY of one estimator output)."""
    rng = np.random.default_rng(seed)
    found = []
    for t in np.arange(t0, t1, 1.0 / rate_hz):
        w = 2.0 / 3.0
        p = np.array([3 * np.cos(w * t), 3 * np.sin(w * t), -2.0]) + noise_m * rng.standard_normal(3)
        v = np.array([-2 * np.sin(w * t), 2 * np.cos(w * t), 0.0]) + 0.05 * rng.standard_normal(3)
        for k in range(2 if twice else 1):
            if check.update(float(t) + 0.001 * k, p, v):
                found.append(t)
    return found


def test_a_live_estimate_in_flight_is_no_fault():
    chk = EstimateCheck()
    assert _flight(chk) == [] and chk.fault is None and chk.velocity_ok


def test_a_jump_is_found_on_its_first_sample_and_the_velocity_still_counts():
    chk = EstimateCheck()
    _flight(chk, t1=2.0)
    good = chk.last_good
    assert chk.update(2.0, good.pos_ned_m + good.vel_ned_mps / 30 + np.array([2.0, 0.0, 0.0]), good.vel_ned_mps)
    assert "jumped 2.0" in chk.fault and chk.velocity_ok
    assert chk.last_good is good  # the beacon goes on carrying the last sample before the jump
    # the velocity stays live after the jump: no velocity fault
    for k in range(1, 30):
        chk.update(2.0 + k / 30, good.pos_ned_m + 2.0, good.vel_ned_mps + 0.01 * k)
    assert chk.velocity_ok and chk.last_good is good


def test_a_freeze_is_found_after_freeze_s_not_before():
    chk = EstimateCheck(PositionFaultConfig(freeze_s=0.3))
    _flight(chk, t1=2.0)
    p, v = chk.last_good.pos_ned_m, chk.last_good.vel_ned_mps
    t0 = chk.last_good.stamp_s
    results = [(t, chk.update(t, p, v)) for t in t0 + np.arange(1, 12) / 30]
    first = [t for t, f in results if f]
    assert len(first) == 1 and first[0] - t0 >= 0.3 - 1e-9 and first[0] - t0 < 0.3 + 1 / 30 + 1e-9
    assert "frozen" in chk.fault and not chk.velocity_ok


def test_after_a_jump_a_frozen_or_stepping_velocity_is_a_velocity_fault():
    for stuck in (True, False):
        chk = EstimateCheck()
        _flight(chk, t1=2.0)
        g = chk.last_good
        chk.update(2.0, g.pos_ned_m + 3.0, g.vel_ned_mps)
        assert chk.fault and chk.velocity_ok
        if stuck:
            for k in range(1, 15):
                chk.update(2.0 + k / 30, g.pos_ned_m + 3.0 + 0.01 * k, g.vel_ned_mps)  # position moves, v stuck
            assert "velocity unchanged" in chk.velocity_fault
        else:
            assert chk.update(2.0 + 1 / 30, g.pos_ned_m + 3.0, g.vel_ned_mps + np.array([0.0, 3.0, 0.0]))
            assert "velocity stepped" in chk.velocity_fault


def test_a_gap_restarts_the_test_and_reset_starts_a_new_flight():
    chk = EstimateCheck()
    _flight(chk, t1=2.0)
    g = chk.last_good
    # 1.5 s without samples (the ladder's stale path), then far away: a restart, not a jump
    assert not chk.update(g.stamp_s + 1.5, g.pos_ned_m + 5.0, g.vel_ned_mps) and chk.fault is None
    chk.update(g.stamp_s + 1.6, g.pos_ned_m + 50.0, g.vel_ned_mps)
    assert chk.fault is not None
    chk.reset()
    assert chk.fault is None and chk.last_good is None and chk.velocity_ok


@pytest.mark.parametrize("kwargs", [{"jump_m": 0.0}, {"freeze_s": -1.0}, {"speed_gain_per_s": 0.0},
                                    {"speed_integral_per_s2": 50.0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError, match="position_fault"):
        PositionFaultConfig(**kwargs)


def test_the_velocity_descent_dead_reckons_its_height_and_crawls_near_the_ground():
    good = GoodSample(0.0, np.array([5.0, 5.0, -2.0]), np.array([1.0, 0.0, 0.0]))
    d = VelocityDescent(PositionFaultConfig(), good, 0.0, 0.0, descent_speed_mps=0.5, crawl_speed_mps=0.2,
                        crawl_height_m=1.2, floor_depth_m=1.5, tilt_accel_max_mps2=3.0)
    assert d.height_m == pytest.approx(2.0) and not d.crawling
    a = d.step(0.0, np.array([1.0, 0.0, 0.0]))
    assert a[0] < 0 and abs(a[0]) <= 3.0 + 1e-9 and a[2] > 0  # brakes (within the tilt) and starts down
    t = 0.0
    while not d.crawling:
        t += 0.05
        d.step(t, np.array([0.0, 0.0, 0.5]))
    assert t == pytest.approx(1.6, abs=0.06)  # 0.8 m at 0.5 m/s
    a = d.step(t + 0.05, np.array([0.0, 0.0, 0.5]))
    assert a[2] < 0  # slowing to the crawl
    for k in range(260):
        d.step(t + 0.1 + 0.05 * k, np.array([0.0, 0.0, 0.2]))
    assert not d.below_floor  # 13 s at 0.2 m/s: 2.6 m, from 1.2 m above the ground to 1.4 m below
    for k in range(260, 280):
        d.step(t + 0.1 + 0.05 * k, np.array([0.0, 0.0, 0.2]))
    assert d.below_floor  # and on, past the 1.5 m floor


def test_a_sample_clock_gone_wrong_never_switches_the_jump_test_off():
    """The autopilot's sample time gives the jump test its gap where it is plausible; one that leaps ahead
    (a broken time_usec) falls back to the receipt gap, so a real jump is still found."""
    chk = EstimateCheck()
    v = np.array([1.0, 0.0, 0.0])
    for k in range(20):
        assert not chk.update(0.01 * k, np.array([0.01 * k, 0.0, -2.0]), v, sample_s=1000.0 * k)
    assert chk.update(0.20, np.array([2.0, 0.0, -2.0]), v, sample_s=20000.0)  # 1.8 m off in 10 ms
    assert "jumped" in chk.fault
