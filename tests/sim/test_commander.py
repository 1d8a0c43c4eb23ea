"""PX4 commander semantics driven with a float clock (no sockets)."""

import pytest

from sim.commander import (
    ACCEPTED,
    OFFBOARD_FAILOVER_DELAY_S,
    TEMPORARILY_REJECTED,
    Commander,
    Control,
    NavState,
    Px4Params,
    nav_state_from_custom,
)
from sim.land_detector import LandInputs


def make(action="hold"):
    return Commander(Px4Params.defaults(failsafe_action=action, hover_thrust_norm=0.49))


def air(c, t, thrust=0.49):
    c.update(t, False, LandInputs(c.armed, thrust, (0.0, 0.0, 0.0), 0.0, 9.8, c.climb_rate_control(), False))


def ground(c, t, thrust=0.0, *, auto=False, descend=False):
    """On the ground at rest: ``auto`` = PX4 flies the climb rate (Hold/Land), ``descend`` = it commands a descent."""
    c.update(t, True, LandInputs(c.armed, thrust, (0.0, 0.0, 0.0), 0.0, 9.81, auto, descend))


def fly(c, t=0.0):
    c.on_setpoint(t)
    assert c.set_mode(t, NavState.OFFBOARD) == ACCEPTED
    assert c.arm(t, force=False) == ACCEPTED
    air(c, t + 0.01)
    return t + 0.01


def test_arming_rules():
    c = make()
    assert c.nav_state is NavState.AUTO_LOITER  # PX4 v1.16 SITL boots showing Hold (the recorded ACK matrix)
    assert c.arm(0.0, force=False) == ACCEPTED  # and arms in Hold on the ground
    assert c.disarm(0.1, force=False) == ACCEPTED
    c.set_mode(0.2, NavState.POSCTL)
    assert c.arm(0.3, force=False) == TEMPORARILY_REJECTED  # Position mode without RC
    c.set_mode(0.0, NavState.OFFBOARD)
    assert c.arm(0.0, force=False) == TEMPORARILY_REJECTED  # no setpoint stream
    c.on_setpoint(0.5)
    assert c.arm(1.0, force=False) == ACCEPTED
    assert c.arm(1.1, force=False) == ACCEPTED  # idempotent
    assert c.control() is Control.OFFBOARD


def test_force_arm_bypasses_checks_and_land_mode_prevents_arming():
    c = make()
    c.set_mode(0.0, NavState.AUTO_LAND)
    assert c.arm(0.0, force=False) == TEMPORARILY_REJECTED
    assert c.arm(0.0, force=True) == ACCEPTED


def test_offboard_in_air_needs_fresh_setpoint():
    c = make()
    t = fly(c)
    c.set_mode(t, NavState.AUTO_LOITER)
    assert c.set_mode(t + 2.0, NavState.OFFBOARD) == TEMPORARILY_REJECTED
    c.on_setpoint(t + 2.0)
    assert c.set_mode(t + 2.1, NavState.OFFBOARD) == ACCEPTED


@pytest.mark.parametrize("action,expected", [("hold", NavState.AUTO_LOITER), ("land", NavState.AUTO_LAND)])
def test_offboard_loss_after_com_of_loss_t(action, expected):
    c = make(action)
    t = fly(c)
    air(c, t + 1.0 + OFFBOARD_FAILOVER_DELAY_S - 0.02)  # COM_OF_LOSS_T plus PX4's failover delay
    assert c.nav_state is NavState.OFFBOARD and c.failsafe is None
    air(c, t + 1.0 + OFFBOARD_FAILOVER_DELAY_S + 0.01)
    assert c.nav_state is expected
    # setpoints coming back never re-enter OFFBOARD by themselves
    c.on_setpoint(t + 1.5)
    air(c, t + 1.6)
    assert c.nav_state is expected


def test_failsafe_cleared_by_mode_change_and_disarm_shows_previous_mode():
    c = make("land")
    t = fly(c)
    air(c, t + 1.3)
    assert c.nav_state is NavState.AUTO_LAND
    for k in range(305):  # PX4's Land on the ground: descent commanded, minimum thrust after contact
        ground(c, t + 5.0 + 0.01 * k, 0.12, auto=True, descend=True)
    assert c.landed and c.armed  # contact, maybe landed, landed: 3 x 1 s (SIH's hysteresis)
    for k in range(210):
        ground(c, t + 8.05 + 0.01 * k, 0.12, auto=True, descend=True)  # COM_DISARM_LAND = 2 s
    assert not c.armed
    assert c.nav_state is NavState.OFFBOARD


def test_nav_land_then_disarm_returns_to_offboard():
    c = make()
    t = fly(c)
    c.land(t)
    assert c.nav_state is NavState.AUTO_LAND and c.control() is Control.LAND
    for k in range(520):
        ground(c, t + 3.0 + 0.01 * k, 0.12, auto=True, descend=True)
    assert not c.armed and c.nav_state is NavState.OFFBOARD


def test_hold_on_the_ground_never_lands_and_loiter_is_the_mode_after_disarm():
    """PX4's Hold commands no descent, so its land detector never sees ground contact: a vehicle put in
    Hold on the ground while armed stays armed and IN_AIR (what lifted vehicles off on real PX4)."""
    c = make()
    t = fly(c)
    c.set_mode(t, NavState.AUTO_LOITER)
    for k in range(1000):
        ground(c, t + 0.01 * k, 0.3, auto=True)
    assert c.armed and not c.landed
    assert c.disarm(t + 10.0, force=False) == TEMPORARILY_REJECTED
    c.disarm(t + 10.0, force=True)
    assert not c.armed and c.nav_state is NavState.AUTO_LOITER


def test_preflight_auto_disarm():
    c = make()
    c.on_setpoint(0.0)
    c.set_mode(0.0, NavState.OFFBOARD)
    c.arm(0.0, force=False)
    for k in range(1, 100):
        c.on_setpoint(k * 0.1)
        ground(c, k * 0.1)
    assert c.armed
    c.on_setpoint(10.0)
    ground(c, 10.01)
    assert not c.armed


def test_disarm_in_air_and_termination():
    c = make()
    t = fly(c)
    assert c.disarm(t, force=False) == TEMPORARILY_REJECTED
    c.terminate(t)
    assert c.nav_state is NavState.TERMINATION and not c.armed and c.control() is Control.OFF
    assert c.set_mode(t, NavState.OFFBOARD) == TEMPORARILY_REJECTED
    assert c.arm(t, force=True) == TEMPORARILY_REJECTED


def test_custom_mode_decoding():
    assert nav_state_from_custom(6, 0) is NavState.OFFBOARD
    assert nav_state_from_custom(4, 3) is NavState.AUTO_LOITER
    assert nav_state_from_custom(4, 6) is NavState.AUTO_LAND
    assert nav_state_from_custom(4, 4) is None  # missions are not simulated


def test_param_store_types():
    p = Px4Params.defaults(failsafe_action="land", hover_thrust_norm=0.49)
    value, ptype = p.wire_value("COM_OBL_RC_ACT")
    import struct

    assert struct.unpack("<i", struct.pack("<f", value))[0] == 4
    assert not p.set("NO_SUCH_PARAM", 1)
    assert not p.set("COM_OF_LOSS_T", float("nan"))
