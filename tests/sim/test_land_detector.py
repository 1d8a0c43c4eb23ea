"""The simulator's land detector follows PX4 v1.16's MulticopterLandDetector (sim/land_detector.py)."""

import pytest

from sim.land_detector import LandDetector, LandDetectorParams, LandInputs

HOVER = 0.49


def run(det, t0, seconds, *, thrust, vz=0.0, auto=False, descend=False, force=9.81, rate=0.0, armed=True):
    t = t0
    for _ in range(int(round(seconds / 0.01))):
        t += 0.01
        det.update(t, LandInputs(armed, thrust, (0.0, 0.0, vz), rate, force, auto, descend))
    return t


def airborne(det):
    return run(det, 0.0, 0.5, thrust=HOVER, vz=-0.5, force=9.8)  # climbing: every stage false at once


def test_offboard_attitude_needs_thrust_at_manthr_min():
    """A vehicle held on the ground at 0.3 thrust (the old landing) is never landed; at 0.09 it is."""
    det = LandDetector(LandDetectorParams(hysteresis_factor=1), hover_thrust_norm=HOVER)
    t = airborne(det)
    assert not det.landed and not det.ground_contact
    t = run(det, t, 20.0, thrust=0.3)
    assert not det.landed and not det.maybe_landed
    t = run(det, t, 20.0, thrust=0.2)  # low throttle: ground contact, but not the minimum thrust
    assert det.ground_contact and not det.maybe_landed and not det.landed
    t = run(det, t, 0.5, thrust=0.09)
    assert det.maybe_landed and not det.landed
    run(det, t, 0.4, thrust=0.09)
    assert det.landed


def test_timings_are_three_hysteresis_stages():
    det = LandDetector(hover_thrust_norm=HOVER)
    t = airborne(det)
    t_contact = t
    while not det.landed:
        t = run(det, t, 0.01, thrust=0.05)
    assert t - t_contact == pytest.approx(3.0, abs=0.05)  # LNDMC_TRIG_TIME: 3 stages x 1/3 s x factor 3 (SIH)
    plain = LandDetector(LandDetectorParams(hysteresis_factor=1), hover_thrust_norm=HOVER)
    t = t_contact = airborne(plain)
    while not plain.landed:
        t = run(plain, t, 0.01, thrust=0.05)
    assert t - t_contact == pytest.approx(1.0, abs=0.05)  # PX4 without a range finder


@pytest.mark.parametrize("vz,rate,force", [(0.3, 0.0, 9.81), (0.0, 0.5, 9.81), (0.0, 0.0, 0.5)])
def test_motion_rotation_or_free_fall_blocks_landing(vz, rate, force):
    det = LandDetector(hover_thrust_norm=HOVER)
    t = airborne(det)
    run(det, t, 3.0, thrust=0.05, vz=vz, rate=rate, force=force)
    assert not det.landed


def test_climb_rate_modes_need_a_commanded_descent():
    """PX4's Hold (no descent commanded) never finds ground contact; Land at minimum thrust does."""
    det = LandDetector(LandDetectorParams(hysteresis_factor=1), hover_thrust_norm=HOVER)
    t = airborne(det)
    t = run(det, t, 10.0, thrust=0.12, auto=True, descend=False)
    assert not det.ground_contact and not det.landed
    run(det, t, 1.2, thrust=0.12, auto=True, descend=True)
    assert det.landed


def test_landed_turns_false_at_once_and_disarmed_is_landed():
    det = LandDetector(LandDetectorParams(hysteresis_factor=1), hover_thrust_norm=HOVER)
    t = run(det, 0.0, 0.1, thrust=0.0)
    assert det.landed  # PX4 boots landed
    t = run(det, t, 0.02, thrust=0.3)
    assert not det.landed
    run(det, t, 1.05, thrust=0.3, armed=False)  # disarmed: every stage true, through the same hysteresis
    assert det.landed
