"""Flight stack against the built-in simulator in virtual time (real MAVLink bytes, no sockets)."""

import math

import numpy as np
import pytest

from flight.controller import ControllerConfig
from flight.ladder import LadderConfig, Rung
from flight.neighbours import NeighbourMode, NeighbourState
from flight.vehicle import Phase
from sim.config import load_sim_config
from stress.flight_lockstep import LoopbackFlight

PORTS = {"bind_base_port": 33000, "send_base_port": 33050, "feed.base_port": 33100}


def harness(n=1, realism=True, seed=1, ctrl=None, **over):
    cfg = load_sim_config(vehicles=n, **PORTS, **{"realism.enabled": realism, "realism.seed": seed}, **over)
    return LoopbackFlight(cfg, ctrl)


@pytest.fixture(scope="module")
def flown():
    """One takeoff shared by the hover and step checks (realism on: noise, latency, gusts)."""
    h = harness()
    assert h.takeoff(2.0)
    h.run_for(2.0)
    hover_target = h.sessions[0].target_ned_m.copy()
    n0 = len(h.trace.t_s)
    h.run_for(10.0)
    hover = np.linalg.norm(np.array(h.trace.pos_ned_m)[n0:, 0] - hover_target, axis=1)
    goal = hover_target + np.array([4.0, 0.0, 0.0])
    t0 = h.now_s
    h.goto([goal])
    n1 = len(h.trace.t_s)
    h.run_for(6.0)
    step = np.array(h.trace.pos_ned_m)[n1:, 0]
    t = np.array(h.trace.t_s)[n1:] - t0
    return h, hover, goal, step, t


def test_hover_holds_within_10_cm_two_sigma_with_gusts(flown):
    _, hover, *_ = flown
    assert np.percentile(hover, 95) <= 0.10, np.percentile(hover, 95)


def test_4_m_step_reaches_within_c_in_4_s_with_little_overshoot(flown):
    h, _, goal, step, t = flown
    err = np.linalg.norm(step - goal, axis=1)
    assert np.any(err <= 0.2)
    assert t[np.argmax(err <= 0.2)] <= 4.0
    assert (step[:, 0] - goal[0]).max() <= 0.1
    c = h.sessions[0].ctrl
    assert c.stats["failed"] == 0 and c.stats["solved"] > 1000


def test_motor_saturation_is_rare_and_setpoints_stay_in_range(flown):
    h, *_ = flown
    w = h.world
    assert w.saturated_steps[0] / w.airborne_steps[0] <= 0.01
    sp = h.sessions[0].last_setpoint
    assert 0.0 <= sp.thrust_norm <= 1.0
    assert np.all(np.abs(sp.rates_frd_radps) <= math.radians(220.0))


def test_mean_wind_offset_is_removed_by_the_disturbance_estimate():
    h = harness(realism=True, **{"realism.wind_mean_ned_mps": (2.0, -1.0, 0.0), "realism.gust_sigma_mps": 0.0})
    assert h.takeoff(2.0)
    h.run_for(6.0)
    target = h.sessions[0].target_ned_m
    n0 = len(h.trace.t_s)
    h.run_for(3.0)
    mean_err = np.array(h.trace.pos_ned_m)[n0:, 0].mean(axis=0) - target
    assert np.linalg.norm(mean_err) < 0.05, mean_err
    d = h.sessions[0].ctrl.observer.d_hat
    assert d[0] > 1.0 and d[1] < -0.5  # drag on 2 m/s and -1 m/s of wind, 1 N/(m/s) on 1 kg


def test_bad_subgoals_are_rejected_or_clipped_and_flight_continues():
    ctrl = ControllerConfig(fence_lo_ned_m=(-5.0, -5.0, -10.0), fence_hi_ned_m=(5.0, 5.0, 1.0))
    h = harness(realism=False, ctrl=ctrl)
    assert h.takeoff(2.0)
    s = h.sessions[0]
    assert not s.goto(h.now_s, [math.nan, 0.0, -2.0])
    assert s.goto(h.now_s, [20.0, 0.0, -2.0])
    h.run_for(6.0)
    kinds = [e.kind for e in s.take_events()]
    assert "subgoal_rejected" in kinds and "subgoal_clipped" in kinds
    pos = h.world.truth.pos_ned_m[0]
    assert pos[0] == pytest.approx(5.0, abs=0.15)  # at the fence, not beyond it
    assert s.phase is Phase.FLYING


def test_neighbour_from_the_future_is_rejected_and_a_lost_one_stays_an_obstacle():
    h = harness(realism=False)
    assert h.takeoff(2.0)
    c = h.sessions[0].ctrl
    own = h.sessions[0].link.state.state_vector()
    now = h.now_s
    nbs = {5: NeighbourState(5, (1.0, 0.0, -2.0), (0.0, 0.0, 0.0), now + 1.0, NeighbourMode.MISSION),
           6: NeighbourState(6, (0.0, 6.0, -2.0), (0.0, 0.0, 0.0), now - 5.0, NeighbourMode.MISSION),
           7: NeighbourState(7, (0.0, -1.5, -2.0), (0.0, 0.0, 0.0), now - 0.02, NeighbourMode.FALLBACK),
           9: NeighbourState(9, (1.2, 0.0, -2.0), (0.0, 0.0, 0.0), now - 5.0, NeighbourMode.MISSION)}
    slots, pos, _ = c.neighbour_slots(own, nbs, now, now)
    # 5 refused; 6 and 9, silent for 5 s and not known to be down, stay obstacles (docs/design.md §9); 7 runs no
    # ECBF: all with full responsibility
    assert len(slots) == 3 and all(sl[3] == 1.0 for sl in slots)
    lost = next(sl for sl in slots if np.allclose(sl[0], (0.0, 6.0, -2.0)))
    sc = c.cfg.safety
    cap = sc.d_safe_m + c.cfg.v_max_mps ** 2 / (2 * sc.lost_brake_mps2) + sc.lost_wander_m + sc.estimate_margin_m
    assert lost[4] == pytest.approx(cap) and lost[4] > c.ecbf.d_eff_m  # grown with its age, capped
    # the radius never grows over this vehicle: one it was near when it went silent keeps it from closing in
    near = next(sl for sl in slots if np.allclose(sl[0], (1.2, 0.0, -2.0)))
    d_now = float(np.linalg.norm(own[:3] - np.array([1.2, 0.0, -2.0])))
    assert near[4] == pytest.approx(max(c.ecbf.d_eff_m, d_now), abs=0.05) and near[4] < cap
    texts = " ".join(e.text for e in c.events if e.kind == "neighbour_rejected")
    assert "vehicle 5" in texts and "future" in texts and "vehicle 6" not in texts
    with pytest.raises(ValueError):
        NeighbourState(8, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), now)


def test_injected_solver_failures_walk_the_ladder_to_a_landing():
    ctrl = ControllerConfig(ladder=LadderConfig(shifted_max=5, brake_s=1.0))
    h = harness(realism=False, ctrl=ctrl)
    assert h.takeoff(2.0)
    s = h.sessions[0]
    s.take_events()
    s.ctrl.inject_failures = 3  # short fault: shifted solution, then back to nominal
    rungs = []
    for _ in range(10):
        h.step()
        rungs.append(s.last_setpoint.rung)
    assert rungs[:3] == [Rung.SHIFTED] * 3 and rungs[-1] is Rung.NOMINAL
    s.ctrl.inject_failures = 10_000  # the solver never recovers
    modes = set()
    for _ in range(100):
        h.step()
        modes.add(s.neighbour_mode())
    assert s.last_setpoint.rung is Rung.BRAKING and NeighbourMode.FALLBACK in modes
    assert h.wait_phase(Phase.LANDED, 30.0)  # braking from 2 m at the crawl speed (0.15 m/s): ~23 s
    ladder = [e.text for e in s.take_events() if e.kind == "ladder"]
    assert any("nominal -> shifted" in t for t in ladder)
    assert any("shifted -> braking" in t for t in ladder)
    assert any("braking -> landing" in t for t in ladder)
    assert not h.world.commanders[0].armed


def test_stale_state_estimate_commands_px4_hold_and_does_not_retake_control():
    h = harness(realism=False)
    assert h.takeoff(2.0)
    s = h.sessions[0]
    real_receive = s.receive
    s.receive = lambda data, now_s, stream=False: None  # telemetry lost
    h.run_for(0.6)
    assert s.phase is Phase.EXTERNAL
    s.receive = real_receive
    h.run_for(2.0)
    from sim.commander import NavState
    assert h.world.commanders[0].nav_state is NavState.AUTO_LOITER
    assert s.phase is Phase.EXTERNAL  # telemetry back, still PX4's: never re-enters OFFBOARD by itself
    assert any("stale" in e.text for e in s.take_events())


def test_unsafe_failsafe_parameter_refuses_to_arm():
    """PX4's defaults (the simulator's start) without --set-px4-params: refused, with both reasons."""
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": False})
    h = LoopbackFlight(cfg, set_params=())
    assert h.wait_phase(Phase.PREFLIGHT_FAILED, 5.0)
    assert "COM_OBL_RC_ACT = 0" in h.sessions[0].preflight_problems[0]
    assert "COM_OF_LOSS_T = 1 s" in h.sessions[0].preflight_problems[1]
    assert not h.sessions[0].takeoff(h.now_s, 2.0)
    h.run_for(2.0)
    assert not h.world.commanders[0].armed


def test_vehicle_armed_at_link_up_is_observe_only():
    h = harness(realism=False)
    assert h.takeoff(2.0)
    from flight.controller import FlightController
    from flight.link import LinkConfig, Px4Link
    from flight.vehicle import FlightSession

    # a restarted daemon meets the vehicle in the air
    before = int(h.world.setpoints_accepted[0])
    link = Px4Link(LinkConfig(sysid=1, origin_ned_m=tuple(h.world.spawn_ned_m[0])))
    h.sessions[0] = FlightSession(link, FlightController(nmpc=h.sessions[0].ctrl.nmpc.clone()))
    h.run_for(3.0)
    s = h.sessions[0]
    assert s.phase is Phase.OBSERVE_ONLY and s.neighbour_mode() is NeighbourMode.OBSERVE_ONLY
    assert int(h.world.setpoints_accepted[0]) == before  # it sent nothing that flies the vehicle
    assert not s.takeoff(h.now_s, 2.0)


def test_rates_output_option_flies_too():
    h = harness(realism=False, ctrl=ControllerConfig(output="rates", lookahead_s=0.1))
    assert h.takeoff(2.0)
    h.goto([h.sessions[0].target_ned_m + np.array([2.0, 0.0, 0.0])])
    h.run_for(4.0)
    assert h.sessions[0].last_setpoint.kind == "rates"
    assert h.sessions[0].position_error_m() < 0.2


@pytest.mark.parametrize("fault", ["raise", "nan"])
def test_an_error_inside_a_control_tick_is_a_counted_fault_the_ladder_flies(fault):
    """docs/design.md §9: a controller that raises, or returns a setpoint the link will not encode (NaN thrust), never
    escapes the tick: it is counted and logged with its cause, the braking fallback flies, the vehicle stays
    up and the controller takes over again when it recovers."""
    from dataclasses import replace

    h = harness(realism=False)
    assert h.takeoff(2.0)
    s = h.sessions[0]
    real_tick = s.ctrl.tick

    def broken(*a, **k):
        if fault == "raise":
            raise RuntimeError("injected")
        return replace(real_tick(*a, **k), thrust_norm=float("nan"))

    s.ctrl.tick = broken
    sent = int(h.world.setpoints_accepted[0])
    h.run_for(0.5)
    assert s.fault_ticks >= 45 and ("injected" in s.last_fault if fault == "raise" else "non-finite" in s.last_fault)
    assert int(h.world.setpoints_accepted[0]) - sent >= 45  # a valid setpoint every tick
    assert s.last_setpoint.rung is Rung.BRAKING and not s.last_setpoint.solved
    assert any(e.kind == "fault" for e in s.take_events())
    s.ctrl.tick = real_tick
    h.run_for(2.0)
    assert s.phase is Phase.FLYING and s.last_setpoint.rung is Rung.NOMINAL
    assert h.world.truth.pos_ned_m[0][2] < -1.5  # never sank


def test_a_hold_during_the_climb_holds_at_the_takeoff_altitude_not_on_the_ground():
    """A hold (an operator's, or the silence contract's) 0.1 s into the take-off: the vehicle stops its horizontal
    way but still climbs, and is declared flying only at its take-off altitude. Held where it was, the take-off
    counted as done at once and the vehicle "flew" on the ground (the lockstep harness, bursty loss: FLYING at
    -0.03 m, the whole mission on the ground)."""
    h = harness(realism=False)
    s = h.sessions[0]
    assert h.wait_phase(Phase.READY, 5.0)
    s.takeoff(h.now_s, 2.0)
    assert h.wait_phase(Phase.TAKEOFF, 5.0)
    h.run_for(0.1)
    assert s.hold(h.now_s)
    assert h.wait_phase(Phase.FLYING, 15.0)
    alt = -float(h.world.truth.pos_ned_m[0][2])
    assert alt >= 1.7, alt


@pytest.mark.parametrize("zero", [True, False])
def test_an_estimate_off_the_ground_on_the_pad_is_zeroed_at_take_off(zero):
    """PX4 SIH's EKF2 read the vehicle 0.2-0.65 m up (or under the ground) on the pad before arming, and the
    beacon (and the barrier's own position) carried that error the whole flight. Zeroed at take-off, the estimate
    agrees with the truth in the air; without it (zero=False, the old behaviour) it is off by the pad's reading,
    which shows that the check can fail. The take-off altitude is the true one either way (it is relative)."""
    from dataclasses import replace
    h = harness(realism=False)
    s = h.sessions[0]
    s.cfg = replace(s.cfg, zero_height_on_ground=zero)
    h.world.endpoints[0].est_bias_ned_m = np.array([0.0, 0.0, -0.5])  # the estimate reads 0.5 m up, standing
    assert h.takeoff(2.0)
    h.run_for(4.0)
    true_z = float(h.world.truth.pos_ned_m[0][2])
    est_err = float(s.state.pos_ned_m[2]) - true_z
    assert abs(-true_z - 2.0) < 0.25, true_z
    if zero:
        assert abs(est_err) < 0.05, est_err
        assert any("height zeroed on the ground (the estimate read +0.50 m)" in e.text for e in s.take_events())
        assert np.all(np.abs(s.velocity_bias.bias) < 0.1), s.velocity_bias.bias  # the shift was not read as motion
    else:
        assert abs(est_err + 0.5) < 0.05, est_err


def test_a_take_off_with_the_estimate_far_off_the_ground_is_refused():
    """2 m off the ground on the pad is no drift but a wrong origin or a broken estimator: refused, said why."""
    h = harness(realism=False)
    s = h.sessions[0]
    h.world.endpoints[0].est_bias_ned_m = np.array([0.0, 0.0, 2.0])  # reads 2 m under the ground
    assert h.wait_phase(Phase.READY, 5.0)
    h.run_for(0.2)
    assert not s.takeoff(h.now_s, 2.0)
    assert s.phase is Phase.READY
    texts = [e.text for e in s.take_events()]
    assert any("estimate reads -2.00 m above the origin's ground" in t for t in texts), texts


def test_a_take_off_pushed_sideways_by_a_neighbour_still_ends_at_its_altitude():
    """A neighbour hovering 0.4 m beside the take-off point, at the take-off altitude: the barrier keeps the vehicle
    d_eff away, so it never reaches its take-off point. The take-off is judged by altitude and vertical speed (the
    climb is what it is for); judged by the 3-D distance to the point, it never ended and the daemon, which sends
    subgoals only to a flying vehicle, left it hovering there for the whole mission."""
    h = harness(realism=False)
    s = h.sessions[0]
    assert h.wait_phase(Phase.READY, 5.0)
    spawn = h.world.truth.pos_ned_m[0].copy()
    beside = (float(spawn[0]) + 0.4, float(spawn[1]), float(spawn[2]) - 2.0)
    tick = s.tick

    def with_neighbour(now_s, swarm_now_s, neighbours, *a, **k):
        nb = {**neighbours, 7: NeighbourState(7, beside, (0.0, 0.0, 0.0), now_s, NeighbourMode.MISSION)}
        return tick(now_s, swarm_now_s, nb, *a, **k)

    s.tick = with_neighbour
    s.takeoff(h.now_s, 2.0)
    assert h.wait_phase(Phase.FLYING, 20.0), s.phase
    p = h.world.truth.pos_ned_m[0]
    assert abs(-(float(p[2]) - float(spawn[2])) - 2.0) <= 0.25, p
    assert np.linalg.norm(p - np.array(beside)) >= 0.6, p  # kept clear of the neighbour, not at its point


def test_a_take_off_held_above_its_altitude_by_neighbours_still_ends():
    """Four neighbours appear in a tight ring just under the take-off point once the vehicle climbs through it: the
    barrier keeps the vehicle above them, higher than its take-off altitude. Any height at or above the altitude
    ends the take-off. Judged on |height - altitude| alone it never ended: with beacons 0.6 s late, vehicles held
    4-7 m up this way stayed in `takeoff` for the whole mission (px4-sih, beacon-delay, circle, seed 11)."""
    h = harness(realism=False)
    s = h.sessions[0]
    assert h.wait_phase(Phase.READY, 5.0)
    spawn = h.world.truth.pos_ned_m[0].copy()
    ring = [(float(spawn[0]) + dn, float(spawn[1]) + de, float(spawn[2]) - 1.8)
            for dn, de in ((0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2))]
    tick = s.tick
    shown = [False]

    def with_ring(now_s, swarm_now_s, neighbours, *a, **k):
        shown[0] = shown[0] or -(float(h.world.truth.pos_ned_m[0][2]) - float(spawn[2])) >= 1.9
        nb = dict(neighbours)
        if shown[0]:
            nb.update({7 + j: NeighbourState(7 + j, p, (0.0, 0.0, 0.0), swarm_now_s, NeighbourMode.MISSION)
                       for j, p in enumerate(ring)})
        return tick(now_s, swarm_now_s, nb, *a, **k)

    s.tick = with_ring
    s.takeoff(h.now_s, 2.0)
    assert h.wait_phase(Phase.FLYING, 20.0), s.phase
    assert shown[0]
    alt = -(float(h.world.truth.pos_ned_m[0][2]) - float(spawn[2]))
    assert alt >= 2.3, alt  # held above its altitude by more than the tolerance: the old rule never ended here
