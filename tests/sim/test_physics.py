import math

import numpy as np
import pytest

from flight import quaternion as quat
from flight.airframe import SIH_QUADX, Airframe
from sim.physics import QuadPhysics

G = SIH_QUADX.gravity_mps2


def airborne(n=1, drag=True, alt_m=100.0):
    return QuadPhysics(SIH_QUADX, n, 0.002, drag=drag, spawn_ned_m=np.tile([0.0, 0.0, -alt_m], (n, 1)))


def test_free_fall_without_drag_is_g():
    p = airborne(drag=False)
    for _ in range(500):  # 1 s
        p.step(np.zeros((1, 4)))
    accel = p.state.vel_ned_mps[0, 2] / 1.0
    assert accel == pytest.approx(9.81, abs=0.05)
    assert np.allclose(p.state.vel_ned_mps[0, :2], 0.0)


def test_free_fall_with_linear_drag_matches_closed_form():
    p = airborne(drag=True)
    m, k = SIH_QUADX.mass_kg, SIH_QUADX.drag_linear_n_per_mps
    for step in range(1, 1501):
        p.step(np.zeros((1, 4)))
        if step % 250 == 0:
            t = step * 0.002
            expected = (m * G / k) * (1 - math.exp(-k * t / m))
            assert p.state.vel_ned_mps[0, 2] == pytest.approx(expected, rel=0.01)


def test_hover_thrust_is_an_equilibrium():
    p = airborne()
    h = SIH_QUADX.hover_thrust_norm
    assert h == pytest.approx(0.4903, abs=1e-4)
    p.state.motor_norm[:] = h
    for _ in range(2500):  # 5 s
        p.step(np.full((1, 4), h))
    assert np.abs(p.state.vel_ned_mps).max() < 1e-9
    assert p.state.pos_ned_m[0, 2] == pytest.approx(-100.0, abs=1e-9)


def test_quaternion_norm_preserved_while_tumbling():
    p = airborne(drag=False)
    p.state.rate_frd_radps[:] = [3.0, -2.0, 5.0]
    for _ in range(5000):
        p.step(np.array([[0.9, 0.1, 0.5, 0.3]]))
    assert abs(np.linalg.norm(p.state.q_nb[0]) - 1.0) < 1e-12
    assert np.all(np.isfinite(p.state.rate_frd_radps))


def test_rest_on_ground_without_drift_and_no_fall_through():
    p = QuadPhysics(SIH_QUADX, 2, 0.002, spawn_ned_m=np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    below_hover = np.full((2, 4), 0.3)
    for _ in range(5000):  # 10 s
        p.step(below_hover, wind_ned_mps=np.array([[1.0, 1.0, 0.0]] * 2))
    assert np.all(p.state.on_ground)
    assert np.allclose(p.state.pos_ned_m, [[0, 0, 0], [3, 0, 0]], atol=1e-12)
    assert np.allclose(p.state.vel_ned_mps, 0.0)


def test_dropped_vehicle_lands_and_stops():
    p = airborne(alt_m=2.0)
    for _ in range(2000):
        p.step(np.zeros((1, 4)))
        assert p.state.pos_ned_m[0, 2] <= 0.0
    assert p.state.on_ground[0]
    assert p.state.pos_ned_m[0, 2] == 0.0
    assert np.allclose(p.state.vel_ned_mps, 0.0)


def test_a_vehicle_touching_down_tilted_into_the_wind_is_held_tilted_as_on_px4_sih():
    """PX4 SIH's ground (sih.cpp): it cancels every force while the net force points down, and it neither levels
    the vehicle nor stops its turning. Hovering tilted 12 deg into a 3 m/s wind, then touching down at hover
    thrust: the thrust's vertical part is the weight, so the vehicle is held where it touched, still tilted.
    The ground used to level it on touchdown, which turned the tilted hover thrust into lift: the vehicle left
    the ground at once and the wind carried it off at over 1 m/s."""
    tilt = math.radians(12.0)
    p = QuadPhysics(SIH_QUADX, 1, 0.002, spawn_ned_m=np.array([[0.0, 0.0, -0.02]]))
    p.state.on_ground[:] = False
    p.state.q_nb[0] = quat.from_euler(np.zeros(1), np.array([-tilt]), np.zeros(1))[0]  # nose up: tilted north
    p.state.vel_ned_mps[0] = [0.0, 0.0, 0.2]
    h = SIH_QUADX.hover_thrust_norm
    p.state.motor_norm[:] = h
    wind = np.array([[-3.0, 0.0, 0.0]])  # from the north; the thrust leans into it
    for _ in range(100):  # it touches down within 0.1 s
        p.step(np.full((1, 4), h * 0.98), wind_ned_mps=wind)
    assert p.state.on_ground[0]
    touched = p.state.pos_ned_m[0].copy()
    assert abs(touched[0]) < 0.02 and touched[2] == 0.0
    for _ in range(1000):  # 2 s on the ground, at the same thrust, in the same wind
        p.step(np.full((1, 4), h * 0.98), wind_ned_mps=wind)
    assert p.state.on_ground[0] and np.array_equal(p.state.pos_ned_m[0], touched)
    assert np.degrees(np.arccos(quat.body_z_ned(p.state.q_nb)[0, 2])) == pytest.approx(12.0, abs=0.5)
    for _ in range(500):  # a roll torque on the ground turns it (SIH: no ground torque)
        p.step(np.array([[0.3, 0.1, 0.3, 0.1]]) * 0.5, wind_ned_mps=wind)
    assert p.state.on_ground[0] and np.abs(p.state.rate_frd_radps[0]).max() > 0.1


def test_takeoff_from_ground_when_thrust_beats_weight():
    p = QuadPhysics(SIH_QUADX, 1, 0.002)
    for _ in range(500):
        p.step(np.full((1, 4), 0.7))
    assert not p.state.on_ground[0]
    assert p.state.pos_ned_m[0, 2] < -0.5


def test_motor_lag_first_order():
    p = airborne()
    tau = SIH_QUADX.motor_time_constant_s
    steps = int(round(tau / 0.002))
    for _ in range(steps):
        p.step(np.ones((1, 4)))
    assert p.state.motor_norm[0, 0] == pytest.approx(1 - math.exp(-1), abs=1e-6)


def test_roll_torque_sign_matches_px4_quad_x():
    # motors 1 and 2 (PX4 quad-x: front-left... per docs/design.md §4 signs) spin up -> positive roll torque
    p = airborne(drag=False)
    h = SIH_QUADX.hover_thrust_norm
    p.state.motor_norm[:] = [h - 0.05, h + 0.05, h + 0.05, h - 0.05]
    p.step(np.array([[h - 0.05, h + 0.05, h + 0.05, h - 0.05]]))
    assert p.state.rate_frd_radps[0, 0] > 0
    assert abs(p.state.rate_frd_radps[0, 1]) < 1e-12


def test_quaternion_test_vector():
    q = quat.from_euler(math.radians(10), 0.0, math.radians(90))
    assert np.allclose(q, [0.7044, 0.0616, 0.0616, 0.7044], atol=1e-4)


def test_bad_step_size_refused():
    with pytest.raises(ValueError):
        QuadPhysics(SIH_QUADX, 1, 0.01)


def test_nan_motor_commands_never_reach_the_state():
    p = airborne()
    p.step(np.array([[np.nan, np.inf, -np.inf, 0.5]]))
    assert np.all(np.isfinite(p.state.pos_ned_m)) and np.all(np.isfinite(p.state.motor_norm))


def test_airframe_validation():
    with pytest.raises(ValueError, match="cannot hover"):
        Airframe(motor_thrust_max_n=2.0)
    with pytest.raises(ValueError, match="mass_kg"):
        Airframe(mass_kg=-1.0)
