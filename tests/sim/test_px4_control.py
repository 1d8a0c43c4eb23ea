"""The PX4-like inner loops at core level: allocation priorities and step responses."""

import math

import numpy as np
import pytest

from flight import quaternion as quat
from flight.airframe import SIH_QUADX
from sim.config import load_sim_config
from sim.px4_control import Allocator, normalized_allocation
from sim.world import SimWorld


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


def step_response(mode, magnitude):
    cfg = load_sim_config(vehicles=1, **{"realism.enabled": False}, spawn_ne_m=[[0.0, 0.0]])
    w = SimWorld(cfg)
    w.physics.state.pos_ned_m[0] = [0, 0, -50]
    w.physics.state.on_ground[:] = False
    w.physics.state.motor_norm[:] = w.airframe.hover_thrust_norm
    c = w.commanders[0]
    c.on_setpoint(0.0)
    c.set_mode(0.0, __import__("sim.commander", fromlist=["NavState"]).NavState.OFFBOARD)
    c.arm(0.0, force=True)
    h = w.airframe.hover_thrust_norm
    out = []
    t = 0.0
    for k in range(1, 1001):
        t = k * 0.002
        if mode == "attitude":
            w.set_offboard_setpoint(0, t, quat.from_euler(magnitude, 0.0, 0.0), None, h / math.cos(magnitude))
        else:
            w.set_offboard_setpoint(0, t, None, np.array([magnitude, 0.0, 0.0]), h)
        w.advance(t)
        if mode == "attitude":
            out.append(quat.to_euler(w.truth.q_nb[0])[0])
        else:
            out.append(w.truth.rate_frd_radps[0, 0])
    return np.arange(1, 1001) * 0.002, np.array(out)


def metrics(t, y, target):
    overshoot = max(0.0, (y.max() - target) / target)
    outside = np.nonzero(np.abs(y - target) > 0.05 * abs(target))[0]
    settling = t[outside[-1]] if len(outside) else 0.0
    rise = t[np.argmax(y >= 0.9 * target)]
    return rise, settling, overshoot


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
