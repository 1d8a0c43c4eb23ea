"""Fault scenarios on the flight stack in virtual time against the simulator (docs/faults scenarios 2 and 1
in their flight-stack form): a neighbour's daemon frozen or dead in flight."""

import math

import numpy as np
import pytest

from flight import quaternion as quat
from flight.airframe import SIH_QUADX
from flight.controller import Setpoint
from flight.ladder import Rung
from flight.nmpc import NmpcConfig
from flight.vehicle import Phase
from sim.commander import NavState
from sim.config import load_sim_config
from stress.flight_lockstep import LoopbackFlight

PORTS = {"bind_base_port": 33400, "send_base_port": 33450, "feed.base_port": 33500}


def test_a_frozen_neighbour_is_avoided_as_an_obstacle_and_its_vehicle_holds_without_falling():
    """Vehicle 1's daemon freezes for 5 s while hovering in vehicle 0's path. PX4 (COM_OF_LOSS_T 0.5 s, Hold)
    holds it; vehicle 0 keeps it as a lost obstacle (last state, full responsibility, growing capped radius)
    and goes around; ground-truth separation stays above d_safe at every physics step; vehicle 1 loses
    little height and never touches the ground; on resume its daemon does not take the vehicle back."""
    cfg = load_sim_config(vehicles=2, **PORTS, spawn_ne_m=((0.0, 0.0), (4.0, 0.0)),
                          **{"realism.enabled": True, "realism.seed": 5})
    h = LoopbackFlight(cfg)
    assert h.takeoff(2.0)
    h.run_for(1.0)
    alt1 = -h.world.truth.pos_ned_m[1][2]
    h.freeze(1)
    s0 = h.sessions[0]
    s0.goto(h.now_s, np.array([8.0, 0.0, s0.ground_z_ned_m - 2.0]))
    low = alt1
    for _ in range(500):  # 5 s
        h.step()
        low = min(low, -h.world.truth.pos_ned_m[1][2])
    assert h.world.commanders[1].nav_state is NavState.AUTO_LOITER  # PX4's offboard-loss Hold
    assert alt1 - low < 0.5 and not h.world.truth.on_ground[1]
    h.resume(1)
    h.run_for(6.0)
    sep = h.world.separation
    assert sep.violation_steps == 0 and sep.min_distance_m >= 0.5, sep.as_dict()
    assert h.world.truth.pos_ned_m[0][0] > 6.0  # it went past the held vehicle
    s1 = h.sessions[1]
    assert s1.phase is Phase.EXTERNAL and h.world.commanders[1].nav_state is NavState.AUTO_LOITER


def test_leaving_the_geofence_holds_then_lands():
    """docs/design.md §9: a vehicle found outside its geofence (here the fence moves away from it, as an
    estimate jump or a gust would leave it outside) holds for fence_hold_s, refusing new subgoals, then lands
    under control and disarms."""
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": False})
    h = LoopbackFlight(cfg)
    assert h.takeoff(2.0)
    s = h.sessions[0]
    s.ctrl.set_fence((2.0, -5.0, -120.0), (6.0, 5.0, 1e3))
    h.run_for(0.5)
    assert any(e.kind == "geofence" for e in s.take_events())
    assert not s.goto(h.now_s, np.array([3.0, 0.0, -2.0])) and s.phase is Phase.FLYING
    assert h.run_for(3.0, lambda: s.phase is Phase.LANDING)
    assert h.run_for(30.0, lambda: s.phase is Phase.LANDED)
    assert not h.world.commanders[0].armed


@pytest.mark.parametrize("tilt_deg", [0.0, 45.0])
def test_the_worst_last_setpoint_a_frozen_daemon_can_leave_loses_under_half_a_metre(tilt_deg):
    """docs/design.md §9: a companion frozen right after sending the worst setpoint the controller can send
    (thrust cut to zero, level or at the 45 deg tilt limit, raised by the controller's sink limit) leaves
    PX4 holding it for COM_OF_LOSS_T (0.5 s) plus the failover delay; Hold then stops the sink. The vehicle
    loses less than 0.5 m and never touches the ground."""
    cfg = load_sim_config(vehicles=2, **PORTS, spawn_ne_m=((0.0, 0.0), (12.0, 0.0)), **{"realism.enabled": False})
    h = LoopbackFlight(cfg)
    assert h.takeoff(2.0)
    h.run_for(1.0)
    s = h.sessions[0]
    raw = Setpoint("attitude", quat.from_euler(math.radians(tilt_deg), 0.0, 0.0), np.zeros(3), 0.0,
                   Rung.NOMINAL, True, 0.0)
    sp = s.ctrl.limit_sink(raw, s.state.state_vector())
    assert sp.thrust_norm > 0.0 and s.ctrl.stats["sink_limited"] >= 1
    alt0 = -h.world.truth.pos_ned_m[0][2]
    h.freeze(0)
    h.world.receive(0, s.link.attitude_setpoint(h.now_s, sp.q_nb, sp.thrust_norm), h.now_s)
    low = alt0
    for _ in range(400):
        h.step()
        low = min(low, -h.world.truth.pos_ned_m[0][2])
    assert h.world.commanders[0].nav_state is NavState.AUTO_LOITER
    print(f"tilt {tilt_deg:g} deg: thrust {sp.thrust_norm:.3f}, height lost {alt0 - low:.3f} m")
    assert alt0 - low < 0.5 and not h.world.truth.on_ground[0]


@pytest.mark.parametrize("rate_hz", [20.0, 100.0])
def test_a_goal_a_lost_neighbour_sits_on_is_approached_only_to_its_edge(rate_hz):
    """The kill scenario's failure (zone, seed 2008): a killed vehicle holds on its goal, the planner gives that
    goal to another, and its reference pulled it through the lost neighbour's barrier (the barrier is soft:
    an exact-penalty slack) to 0.20 m of it. The reference is now kept outside every static obstacle, so the
    vehicle waits at the obstacle's edge and ground truth never comes within d_safe."""
    from flight.controller import ControllerConfig

    cfg = load_sim_config(vehicles=2, **PORTS, spawn_ne_m=((0.0, 0.0), (5.0, 0.0)),
                          **{"realism.enabled": True, "realism.seed": 3})
    h = LoopbackFlight(cfg, ControllerConfig(rate_hz=rate_hz), tick_hz=rate_hz)
    assert h.takeoff(2.0)
    h.run_for(1.0)
    h.freeze(1)
    h.run_for(2.0)  # stale: vehicle 0 now predicts it lost and stopped
    s0 = h.sessions[0]
    held = h.world.truth.pos_ned_m[1].copy()
    assert s0.goto(h.now_s, np.array([held[0], held[1], s0.ground_z_ned_m - 2.0]))  # the goal it sits on
    h.run_for(10.0)
    sep = h.world.separation
    assert sep.violation_steps == 0 and sep.min_distance_m >= 0.5, sep.as_dict()
    gap = float(np.linalg.norm(h.world.truth.pos_ned_m[0] - h.world.truth.pos_ned_m[1]))
    radius = s0.ctrl.ecbf.lost_radius_m(60.0, s0.ctrl.cfg.safety, s0.ctrl.cfg.v_max_mps)
    assert radius - 0.6 < gap < radius + s0.ctrl.cfg.keep_out_margin_m + 0.6  # waiting at the edge, not away
    assert s0.ctrl.stats["reference_kept_out"] > 0


def _hovering_controller():
    from flight.controller import ControllerConfig, FlightController

    ctrl = FlightController(ControllerConfig(rate_hz=25.0, nmpc=NmpcConfig(nodes=10)))
    x = np.zeros(13)
    x[2], x[6] = -2.0, 1.0  # hovering at 2 m, level
    return ctrl, x


@pytest.mark.parametrize("tilt_deg, thrust", [(30.0, 0.1), (45.0, 0.0), (40.0, 0.3)])
def test_the_sink_limit_raises_only_the_vertical_thrust(tilt_deg, thrust):
    """A plan that cuts its thrust while tilting, raised at its own tilt, accelerated sideways at 7 m/s^2 into a
    neighbour (docs/flight.md#dense-crossings). The raised setpoint keeps the planned horizontal thrust and its
    heading, and meets the sink limit with its vertical part."""
    ctrl, x = _hovering_controller()
    yaw = 0.7
    raw = Setpoint("attitude", quat.from_euler(math.radians(tilt_deg), 0.0, yaw), np.zeros(3), thrust,
                   Rung.NOMINAL, True, 0.0)
    sp = ctrl.limit_sink(raw, x)
    assert ctrl.stats["sink_limited"] == 1
    f_raw, f_new = (-quat.body_z_ned(s.q_nb) * s.thrust_norm for s in (raw, sp))
    np.testing.assert_allclose(f_new[:2], f_raw[:2], atol=1e-9)
    need = (ctrl.af.gravity_mps2 - ctrl.sink_allowed_mps2(0.0)) / ctrl.af.gravity_mps2 * ctrl.hover_norm
    assert -f_new[2] == pytest.approx(need, rel=1e-9)
    assert quat.to_euler(sp.q_nb)[2] == pytest.approx(yaw, abs=1e-9)
    assert sp.thrust_norm <= 1.0


def test_the_sink_limit_keeps_the_vertical_part_first_when_full_thrust_is_short():
    ctrl, x = _hovering_controller()
    x[5] = 2.5  # sinking fast: the limit asks for more than full thrust can give at this tilt
    raw = Setpoint("attitude", quat.from_euler(math.radians(60.0), 0.0, 0.0), np.zeros(3), 0.9, Rung.NOMINAL,
                   True, 0.0)
    sp = ctrl.limit_sink(raw, x)
    f = -quat.body_z_ned(sp.q_nb) * sp.thrust_norm
    need = (ctrl.af.gravity_mps2 - ctrl.sink_allowed_mps2(2.5)) / ctrl.af.gravity_mps2 * ctrl.hover_norm
    assert sp.thrust_norm == pytest.approx(1.0) and -f[2] == pytest.approx(min(1.0, need))
    assert np.linalg.norm(f[:2]) < np.linalg.norm((-quat.body_z_ned(raw.q_nb) * raw.thrust_norm)[:2])


def test_a_sink_limited_setpoint_left_by_a_frozen_daemon_holds_its_height_level():
    """The worst last setpoint raised: thrust cut to zero at the 45 deg tilt limit comes out level, at the thrust
    the sink limit needs (the frozen-daemon test above flies it)."""
    ctrl, x = _hovering_controller()
    raw = Setpoint("attitude", quat.from_euler(math.radians(45.0), 0.0, 0.0), np.zeros(3), 0.0, Rung.NOMINAL,
                   True, 0.0)
    sp = ctrl.limit_sink(raw, x)
    assert quat.body_z_ned(sp.q_nb)[2] == pytest.approx(1.0) and 0.0 < sp.thrust_norm < ctrl.hover_norm


def test_the_plan_keeps_to_the_sink_limiters_envelope():
    """The plan's down speed at each stage stays within what the sink limiter lets the vehicle reach, so it never
    counts on a thrust cut the limiter would not fly: with a reference 3 m below, no stage sinks faster."""
    ctrl, x = _hovering_controller()
    env = ctrl.sink_envelope_mps(0.0)
    assert np.all(np.diff(env) >= -1e-12) and env[-1] < 0.45  # the steady sink it allows: 0.42 m/s
    assert env[0] == pytest.approx(ctrl.sink_allowed_mps2(0.0) * ctrl.nmpc.cfg.dt_s)
    fast = ctrl.sink_envelope_mps(1.5)  # sinking faster now: slowed at LANDING_RAMP_MPS2, not stopped at once
    assert fast[0] == pytest.approx(1.5 - 2.0 * ctrl.nmpc.cfg.dt_s)
    nm, n = ctrl.nmpc, ctrl.nmpc.cfg.nodes
    x_ref = np.tile(x, (n + 1, 1))
    x_ref[:, 2] = 1.0  # 3 m below
    u_ref = np.full((n, 4), SIH_QUADX.hover_motor_thrust_n)
    free = nm.clone()
    args = (x, x_ref, u_ref, nm.neighbour_rows([]), np.zeros(3), np.full(3, -1e3), np.full(3, 1e3),
            (ctrl.ecbf.k0, ctrl.ecbf.k1, ctrl.ecbf.p1), 0.0)
    for _ in range(5):
        kept = nm.step(*args, v_down_env_mps=env)
        unbounded = free.step(*args)
    assert kept.ok and np.all(kept.x_traj[1:, 5] <= env + 1e-6)
    assert np.max(unbounded.x_traj[1:, 5] - env) > 0.2  # without it the plan dives faster than the limiter allows
