"""The braking fallback (flight/braking.py): never a larger closing speed than plain braking, within the tilt limit."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.braking import closing_speeds_mps, min_max_closing_accel

A_MAX = 9.81 * math.tan(math.radians(45.0))
H = 0.2

coord = st.floats(-6.0, 6.0, allow_nan=False)
speed = st.floats(-3.0, 3.0, allow_nan=False)
vec3 = st.tuples(coord, coord, st.floats(-1.0, 1.0, allow_nan=False))
vel3 = st.tuples(speed, speed, st.floats(-1.0, 1.0, allow_nan=False))


def worst_closing(p, v, a, nb_pos, nb_vel):
    """The largest closing speed after H with acceleration a (zero when nobody closes)."""
    c = closing_speeds_mps(p, np.asarray(v) + H * np.asarray(a), nb_pos, np.asarray(nb_vel))
    # the neighbours' positions are held: the closing speed is the rate at the current geometry
    return max(0.0, float(np.max(c)))


def clamp(a):
    a = np.array(a, float)
    n = np.linalg.norm(a[:2])
    if n > A_MAX:
        a[:2] *= A_MAX / n
    return a


encounter = st.tuples(
    vel3,  # own velocity
    vel3,  # braking acceleration (any direction, beyond the tilt limit too)
    st.lists(st.tuples(vec3, vel3), min_size=1, max_size=6),
).filter(lambda e: all(math.dist((0, 0, 0), q) > 0.3 for q, _ in e[2]))


@settings(max_examples=400, deadline=None, derandomize=True)
@given(encounter)
def test_never_worse_than_plain_braking_and_within_tilt(e):
    v, a_brake, nbs = e
    p = np.zeros(3)
    a_brake = np.array(a_brake) * 4.0  # up to 12 m/s^2, so the clamp matters
    nb_pos = np.array([q for q, _ in nbs])
    nb_vel = np.array([w for _, w in nbs])
    a = min_max_closing_accel(p, v, nb_pos, nb_vel, a_brake, A_MAX, H)
    assert np.all(np.isfinite(a))
    assert np.linalg.norm(a[:2]) <= A_MAX * (1 + 1e-9)
    assert a[2] == a_brake[2]  # the vertical part is the caller's
    ours = worst_closing(p, v, a, nb_pos, nb_vel)
    assert ours <= worst_closing(p, v, clamp(a_brake), nb_pos, nb_vel) + 1e-6


@settings(max_examples=300, deadline=None, derandomize=True)
@given(encounter)
def test_is_the_minimum_over_the_tilt_disc(e):
    """Against a dense polar grid of the allowed accelerations: the enumeration finds the true minimum."""
    v, a_brake, nbs = e
    p = np.zeros(3)
    nb_pos = np.array([q for q, _ in nbs])
    nb_vel = np.array([w for _, w in nbs])
    a = min_max_closing_accel(p, v, nb_pos, nb_vel, np.array(a_brake), A_MAX, H)
    r, th = np.meshgrid(np.linspace(0.0, A_MAX, 60), np.linspace(0.0, 2 * np.pi, 240, endpoint=False))
    a_grid = np.stack([(r * np.cos(th)).ravel(), (r * np.sin(th)).ravel(), np.full(r.size, a_brake[2])], 1)
    pr = p - nb_pos
    n = pr / np.linalg.norm(pr, axis=1)[:, None]
    vr = (np.asarray(v) + H * a_grid)[:, None, :] - nb_vel[None]  # (grid, neighbour, 3)
    grid = float(np.maximum(0.0, (-np.einsum("gjk,jk->gj", vr, n)).max(axis=1)).min())
    assert worst_closing(p, v, a, nb_pos, nb_vel) <= grid + 1e-6


def test_nobody_closing_means_plain_braking():
    a_brake = np.array([-2.0, 1.0, 0.3])
    a = min_max_closing_accel(np.zeros(3), np.zeros(3), np.array([[3.0, 0, 0]]), np.array([[1.0, 0, 0]]),
                              a_brake, A_MAX, H)
    assert np.array_equal(a, a_brake)


def test_head_on_escapes_sideways_or_back_at_full_tilt():
    """A neighbour 1 m ahead closing at 2 m/s: plain braking (toward it, to a hold point beyond) is replaced
    by the acceleration that opens the distance fastest, at the tilt limit."""
    a = min_max_closing_accel(np.zeros(3), np.zeros(3), np.array([[1.0, 0, 0]]), np.array([[-2.0, 0, 0]]),
                              np.array([1.0, 0.0, 0.0]), A_MAX, H)
    assert np.linalg.norm(a[:2]) == pytest.approx(A_MAX, rel=1e-6)
    assert a[0] == pytest.approx(-A_MAX, rel=1e-6)


def test_squeeze_between_two_neighbours_beats_plain_braking():
    """Moving toward one neighbour while another comes in from the side: braking alone keeps closing on
    both for a while; the chosen acceleration cuts the worst closing speed by more than 0.5 m/s."""
    p, v = np.zeros(3), np.array([0.0, 1.5, 0.0])
    nb_pos = np.array([[0.0, 1.2, 0.0], [1.0, 0.6, 0.0]])
    nb_vel = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])
    a_brake = np.array([0.0, -3.0, 0.0])
    ours = worst_closing(p, v, min_max_closing_accel(p, v, nb_pos, nb_vel, a_brake, A_MAX, H), nb_pos, nb_vel)
    assert ours < worst_closing(p, v, clamp(a_brake), nb_pos, nb_vel) - 0.5


def test_closing_that_braking_sheds_before_the_radius_counts_as_none():
    """A landing cluster with beacons 0.6 s late: neighbours 6-8 m away, closing at up to 1 m/s on their
    extrapolated states, made a braking vehicle accelerate at the tilt limit to 3.9 m/s (px4-sih, beacon-delay,
    circle, seed 11). Closing speed that braking at 3 m/s^2 sheds within the gap to a neighbour's radius counts as
    none: far away the vehicle just brakes; at the radius every bit of closing counts, as before."""
    from flight.braking import closing_allowance_mps
    p, v = np.zeros(3), np.array([0.5, 0.0, 0.0])
    nb_pos = np.array([[7.0, 0.0, 0.0], [-1.0, 6.5, 0.0], [0.0, -6.0, 0.0]])
    nb_vel = np.array([[-1.0, 0.0, 0.0], [0.0, -0.8, 0.0], [0.0, 0.9, 0.0]])
    radius = np.full(3, 3.6)  # d_eff 2.64 m (px4-sih) and the 0.6 s age margin
    a_brake = np.array([-1.5, 0.0, 0.0])
    blind = min_max_closing_accel(p, v, nb_pos, nb_vel, a_brake, A_MAX, H)
    assert np.linalg.norm(blind - a_brake) > 1.0  # the old rule: far, slow closing moves the vehicle off braking
    allow = closing_allowance_mps(p, nb_pos, radius, 3.0)
    assert np.all(allow > 3.0)
    assert min_max_closing_accel(p, v, nb_pos, nb_vel, a_brake, A_MAX, H, allow) == pytest.approx(a_brake)
    at_radius = closing_allowance_mps(p, nb_pos, np.linalg.norm(nb_pos, axis=1), 3.0)
    assert np.all(at_radius == 0.0)
    assert min_max_closing_accel(p, v, nb_pos, nb_vel, a_brake, A_MAX, H, at_radius) == pytest.approx(blind)


@pytest.mark.parametrize("v_down_mps", [-1.5, 0.0, 1.0])
@pytest.mark.parametrize("descend", [True, False])
def test_the_ladders_setpoint_keeps_the_tilt_limit_with_the_vertical_part_it_commands(v_down_mps, descend):
    """The braking and landing rungs make way from a neighbour closing head-on at full tilt, and the vertical
    part gives way to it: a landing rung climbing at 1.5 m/s commanded 3 m/s^2 down on top of the sideways part
    and tilted to 56 degrees (beacons 0.6 s late, px4-sih), sinking as it made way. The sideways part is the
    level tilt disc's, as before (a tighter one let pairs closer than d_safe)."""
    from flight import quaternion as quat
    from flight.controller import FlightController
    from flight.ladder import Rung
    from flight.model import NX, POS, QUAT, VEL

    c = FlightController()
    x = np.zeros(NX)
    x[POS] = [0.0, 0.0, -2.0]
    x[VEL] = [0.0, 0.0, v_down_mps]
    x[QUAT] = quat.from_euler(0.0, 0.0, 0.0)
    tilts = []
    for _ in range(3):  # the descent's integral builds over ticks
        sp = c._brake(x, np.array([[3.0, 0.2, -2.0]]), np.array([[-3.0, 0.0, 0.0]]), np.array([2.9]),
                      Rung.LANDING if descend else Rung.BRAKING, 0.0, descend=descend, now_s=0.0)
        z_b = quat.body_z_ned(sp.q_nb)
        tilts.append(math.degrees(math.acos(float(np.clip(z_b[2], -1.0, 1.0)))))
    limit = c.cfg.nmpc.tilt_max_deg
    assert max(tilts) <= limit + 0.5, tilts
    assert max(tilts) >= 30.0, tilts  # it did make way, with the barrier design's sideways authority
