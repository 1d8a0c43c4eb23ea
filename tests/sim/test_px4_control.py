"""The PX4-like inner loops at core level: allocation priorities and step responses."""

import math

import numpy as np
import pytest

from bench.sim_step import step_metrics, step_response
from flight.airframe import SIH_QUADX
from sim.px4_control import Allocator, normalized_allocation


def test_normalized_mix_matches_px4_quad_x():
    mix = normalized_allocation(SIH_QUADX)
    assert np.allclose(np.abs(mix[:, 0]), 1 / math.sqrt(2))
    assert np.allclose(np.abs(mix[:, 1]), 1 / math.sqrt(2))
    assert np.allclose(np.abs(mix[:, 2]), 1.0)
    assert np.allclose(mix[:, 3], 1.0)


def test_allocation_unsaturated_is_exact():
    a = Allocator(SIH_QUADX)
    torque = np.array([[0.05, -0.03, 0.02]])
    u, achieved = a.allocate(torque, np.array([0.5]))
    assert np.allclose(achieved, torque)
    assert np.allclose(u.mean(), 0.5)


def test_allocation_keeps_roll_pitch_over_thrust_and_yaw():
    a = Allocator(SIH_QUADX)
    torque = np.array([[0.4, 0.0, 0.8]])  # big roll and yaw demand at high thrust
    u, achieved = a.allocate(torque, np.array([0.9]))
    assert np.all((u >= 0) & (u <= 1))
    assert achieved[0, 0] == pytest.approx(0.4, abs=1e-6)  # roll fully achieved
    assert u.mean() < 0.9  # collective reduced to make room (airmode off never raises it)
    assert achieved[0, 2] < 0.8  # yaw gives way first


def metrics(t, y, target):
    m = step_metrics(t, y, target)
    return m["rise_90_s"], m["settling_5pct_s"], m["overshoot"]


def test_attitude_step_20_degrees():
    t, roll = step_response("attitude", math.radians(20))
    rise, settling, overshoot = metrics(t, roll, math.radians(20))
    assert rise < 0.35
    assert settling < 0.8
    assert overshoot < 0.15


def test_body_rate_step_tracked_without_attitude_loop():
    t, p = step_response("rate", 1.0)
    rise, settling, overshoot = metrics(t, p, 1.0)
    assert rise < 0.25 and overshoot < 0.2
    assert p[-1] == pytest.approx(1.0, abs=0.03)
