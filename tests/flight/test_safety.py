import math

import numpy as np
import pytest

from flight.ladder import FailureLadder, LadderConfig, Rung
from flight.neighbours import NeighbourMode
from flight.nmpc import NmpcConfig
from flight.safety import SafetyConfig, _demand, design, right_hand_offset, safety_set


def test_design_numbers_follow_the_documented_calculation():
    cfg = SafetyConfig()
    d = design(cfg)
    # margins add up to d_eff
    assert d.d_eff_m == pytest.approx(0.5 + 2.0 * 0.02 + 0.05 + 0.05 + 0.05)
    # lag-adjusted deceleration available to one robot under the 45 deg tilt bound
    a_tilt = 9.80665
    assert d.a_eff_mps2 == pytest.approx(a_tilt * 2.0 / (2.0 + 2.0 * a_tilt * (0.29 + 0.01)))
    # at a closing speed of 2 v_max each robot's share of the demand fits what it can deliver
    assert d.demand_per_robot_mps2 <= d.a_eff_mps2
    assert 0.5 * _demand(d.p1 / cfg.gain_fraction, d.d_eff_m, 4.0) == pytest.approx(d.a_eff_mps2, rel=1e-6)
    # a robot closing at 2 v_max is inside the safety set before the barrier has to act
    assert d.r_c_m <= d.sensing_radius_m == pytest.approx(0.5 + 2 * 2.0 * 1.5)
    assert d.k1 == pytest.approx(d.p1 + d.p2) and d.k0 == pytest.approx(d.p1 * d.p2)


def test_a_slower_control_rate_gets_gentler_gains_and_an_earlier_barrier():
    fast, slow = design(control_period_s=0.01), design(control_period_s=0.04)
    assert slow.a_eff_mps2 < fast.a_eff_mps2 and slow.p1 < fast.p1 and slow.r_c_m > fast.r_c_m
    assert slow.r_c_m <= slow.sensing_radius_m
    with pytest.raises(ValueError, match="control period"):
        design(control_period_s=0.5)


def test_design_refuses_settings_it_cannot_make_safe():
    with pytest.raises(ValueError, match="safety-set radius"):
        design(SafetyConfig(), v_max_mps=2.0, horizon_s=0.2, tilt_max_deg=10.0)
    with pytest.raises(ValueError):
        NmpcConfig(tilt_max_deg=80.0)


def test_safety_set_is_nearest_first_within_the_radius_and_bounded():
    own = np.zeros(3)
    others = np.array([[3.0, 0, 0], [1.0, 0, 0], [7.0, 0, 0], [2.0, 0, 0], [0.5, 0, 0]])
    assert safety_set(own, others, 6.5, 6).tolist() == [4, 1, 3, 0]
    assert safety_set(own, others, 6.5, 2).tolist() == [4, 1]
    assert safety_set(own, np.zeros((0, 3)), 6.5, 6).tolist() == []


def test_head_on_encounter_is_resolved_to_the_right_by_both():
    a, b = np.array([0.0, 0, 0]), np.array([4.0, 0, 0])
    va, vb = np.array([2.0, 0, 0]), np.array([-2.0, 0, 0])
    off_a = right_hand_offset(a, va, b[None], vb[None], clear_m=2.0, horizon_s=3.0, gain_m=1.5)
    off_b = right_hand_offset(b, vb, a[None], va[None], clear_m=2.0, horizon_s=3.0, gain_m=1.5)
    assert off_a[1] > 0.1  # flying north, right is east
    assert off_b[1] < -0.1  # flying south, right is west: they pass each other on the left
    # receding or parallel neighbours are left alone
    assert not right_hand_offset(a, -va, b[None], vb[None] * 0, clear_m=2.0, horizon_s=3.0, gain_m=1.5).any()


def test_ladder_walks_shifted_braking_landing_and_recovers_from_short_faults():
    lad = FailureLadder(LadderConfig(shifted_max=3, brake_s=1.0, recover_ticks=5))
    t = 0.0
    for _ in range(3):
        t += 0.01
        assert lad.update(t, state_age_s=0.01, solve_ok=False) is Rung.SHIFTED
    assert lad.neighbour_mode() is NeighbourMode.FALLBACK
    t += 0.01
    assert lad.update(t, state_age_s=0.01, solve_ok=True) is Rung.NOMINAL  # a short fault recovers at once
    assert lad.neighbour_mode() is NeighbourMode.MISSION
    for _ in range(4):
        t += 0.01
        lad.update(t, state_age_s=0.01, solve_ok=False)
    assert lad.rung is Rung.BRAKING
    for _ in range(4):  # good solves, but fewer than recover_ticks: still braking
        t += 0.01
        assert lad.update(t, state_age_s=0.01, solve_ok=True) is Rung.BRAKING
    while t < 2.5:
        t += 0.01
        lad.update(t, state_age_s=0.01, solve_ok=False)
    assert lad.rung is Rung.LANDING
    assert lad.neighbour_mode() is NeighbourMode.LANDING
    kinds = [(e.old, e.new) for e in lad.take_events()]
    assert kinds == [(Rung.NOMINAL, Rung.SHIFTED), (Rung.SHIFTED, Rung.NOMINAL), (Rung.NOMINAL, Rung.SHIFTED),
                     (Rung.SHIFTED, Rung.BRAKING), (Rung.BRAKING, Rung.LANDING)]


def test_ladder_stale_state_holds_then_lands_and_never_retakes_control():
    lad = FailureLadder(LadderConfig(stale_s=0.25, lost_s=1.0))
    assert lad.update(0.0, state_age_s=0.3, solve_ok=None) is Rung.HOLD
    assert lad.update(0.5, state_age_s=0.01, solve_ok=True) is Rung.HOLD  # fresh again: still holding
    lad2 = FailureLadder(LadderConfig(stale_s=0.25, lost_s=1.0))
    lad2.update(0.0, state_age_s=0.3, solve_ok=None)
    assert lad2.update(1.2, state_age_s=1.5, solve_ok=None) is Rung.LANDING


@pytest.mark.parametrize("bad", [dict(shifted_max=-1), dict(stale_s=2.0, lost_s=1.0), dict(brake_s=0.0)])
def test_ladder_config_is_validated(bad):
    with pytest.raises(ValueError):
        LadderConfig(**bad)


def test_tilt_bound_matches_the_quaternion_row():
    # the NMPC bounds q_x^2 + q_y^2 <= (1 - cos(tilt)) / 2: exact for a pure tilt
    from flight import quaternion as quat

    q = quat.from_euler(math.radians(45.0), 0.0, 0.7)
    assert q[1] ** 2 + q[2] ** 2 == pytest.approx((1 - math.cos(math.radians(45.0))) / 2, rel=1e-9)


def test_a_lost_neighbour_is_predicted_braking_with_a_growing_capped_radius():
    """docs/design.md §9: beacons stopped -> predicted as PX4 flies it (its last setpoint until the
    offboard-loss failover, coasting, then Hold braking to a stop), full responsibility, radius growing
    with age but never above d_safe + stopping envelope + estimate budget; a neighbour known to be down is
    a static obstacle."""
    from flight.controller import ControllerConfig, FlightController
    from flight.neighbours import NeighbourState

    c = FlightController(ControllerConfig(), nmpc=object())  # neighbour_slots needs no solver
    own = np.zeros(13)
    own[6] = 1.0
    sc = c.cfg.safety
    radii = []
    for age in (0.1, 0.4, 0.8, 3.0, 60.0):
        # 5 m away: its envelope (capped at 4.02 m) never reaches this vehicle, which would stop its growth
        nb = {2: NeighbourState(2, (5.0, 0.0, 0.0), (0.0, 1.5, 0.0), 100.0 - age, NeighbourMode.MISSION)}
        slots, pred, vel = c.neighbour_slots(own, nb, 100.0, 0.0)
        assert len(slots) == 1
        radii.append(slots[0][4])
        if age > c.cfg.neighbour_stale_s:
            coast = min(age, sc.lost_hold_s)
            brake = min(age - coast, 0.5)  # 1.5 m/s stops in 0.5 s at 3 m/s^2
            stop_e = 1.5 * (coast + brake) - 0.5 * sc.lost_brake_mps2 * brake ** 2
            assert slots[0][3] == 1.0 and pred[0][1] == pytest.approx(stop_e)
            assert vel[0][1] == pytest.approx(1.5 - sc.lost_brake_mps2 * brake)
        else:
            assert slots[0][3] == sc.share
    cap = sc.d_safe_m + c.cfg.v_max_mps ** 2 / (2 * sc.lost_brake_mps2) + sc.lost_wander_m + sc.estimate_margin_m
    assert radii == sorted(radii) and radii[-1] == pytest.approx(cap) and radii[-2] == pytest.approx(cap)
    down = {3: NeighbourState(3, (1.0, 1.0, 0.0), (0.5, 0.0, 0.0), 40.0, NeighbourMode.DOWN)}
    slots, pred, vel = c.neighbour_slots(own, down, 100.0, 0.0)
    assert slots[0][3] == 1.0 and slots[0][4] == c.ecbf.d_eff_m and np.all(vel == 0) and pred[0][0] == 1.0


def test_estimate_error_budget_has_the_estimators_p99_as_its_floor():
    """docs/flight.md#estimation: each of e_self and e_neighbour >= the estimator's measured p99 error; a
    configured budget below it is refused with the reason; PX4 SIH's estimate makes the barrier much wider."""
    from flight.safety import ESTIMATE_P99_M

    assert design(SafetyConfig()).d_eff_m == pytest.approx(0.69)  # mocap: as before
    px4 = SafetyConfig.for_estimator("px4-sih")
    assert px4.estimate_error_self_m == px4.estimate_error_neighbour_m == ESTIMATE_P99_M["px4-sih"]
    assert design(px4).d_eff_m == pytest.approx(0.69 - 0.05 + 2 * ESTIMATE_P99_M["px4-sih"])
    with pytest.raises(ValueError, match="below the 'px4-sih' estimator's measured p99"):
        SafetyConfig.for_estimator("px4-sih", 0.3)
    with pytest.raises(ValueError, match="estimator must be one of"):
        SafetyConfig(estimator="gps")
    assert SafetyConfig.for_estimator("px4-sih", 1.2).estimate_margin_m == pytest.approx(2.4)


def test_the_estimators_reported_error_only_enlarges_the_radius():
    import numpy as np

    from flight.controller import ControllerConfig, FlightController
    from flight.neighbours import NeighbourState

    c = FlightController(ControllerConfig(), nmpc=object())
    own = np.zeros(13)
    own[6] = 1.0
    nb = {2: NeighbourState(2, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 10.0, NeighbourMode.MISSION)}
    base = c.neighbour_slots(own, nb, 10.0, 0.0)[0][0][4]
    c.own_pos_std_m = 0.005  # says it is better than the budget: ignored
    assert c.neighbour_slots(own, nb, 10.0, 0.0)[0][0][4] == base
    c.own_pos_std_m = 0.2  # says 0.2 m (1 sigma): 2.58 sigma beyond the budget is added
    assert c.neighbour_slots(own, nb, 10.0, 0.0)[0][0][4] == pytest.approx(base + 2.58 * 0.2 - 0.025)


def test_keep_out_moves_reference_samples_to_the_obstacle_edge_at_their_height():
    from flight.safety import keep_out

    rng = np.random.default_rng(4)
    centres = np.array([[0.0, 0.0, -2.0], [5.0, 0.0, -2.0]])
    radii = np.array([2.0, 1.0])
    p = rng.uniform([-3, -3, -4], [7, 3, 0], size=(400, 3))
    v = rng.normal(size=(400, 3))
    own = np.array([-4.0, 0.5, -2.0])
    q, w, moved = keep_out(p, v, own, centres, radii)
    assert moved
    assert np.all(q[:, 2] == p[:, 2])  # heights untouched: never pushed toward the ground
    for c, r in zip(centres, radii):
        reach = np.sqrt(np.maximum(r * r - (q[:, 2] - c[2]) ** 2, 0.0))
        assert np.all(np.hypot(*(q[:, :2] - c[:2]).T) >= reach - 1e-9)
    untouched = np.all(np.hypot(*(p[:, None, :2] - centres[None, :, :2]).transpose(2, 0, 1))
                       >= np.sqrt(np.maximum(radii ** 2 - (p[:, None, 2] - centres[None, :, 2]) ** 2, 0)), axis=1)
    assert np.array_equal(q[untouched], p[untouched]) and np.array_equal(w[untouched], v[untouched])
    # a sample on the centre goes out toward us; a moved sample's velocity has no part into the obstacle
    q1, w1, _ = keep_out(np.array([[0.0, 0.0, -2.0]]), np.array([[1.0, 0.0, 0.0]]), own, centres[:1], radii[:1])
    assert q1[0, :2] == pytest.approx(2.0 * (own[:2] / np.linalg.norm(own[:2])))
    u = q1[0, :2] / np.linalg.norm(q1[0, :2])
    assert float(w1[0, :2] @ u) >= -1e-12
    q2, w2, moved2 = keep_out(p, v, own, np.zeros((0, 3)), np.zeros(0))
    assert not moved2 and np.array_equal(q2, p)


def test_a_lost_neighbour_is_a_static_obstacle_once_its_predicted_hold_has_stopped_it():
    from flight.controller import ControllerConfig, FlightController
    from flight.neighbours import NeighbourState

    c = FlightController(ControllerConfig(), nmpc=object())
    own = np.zeros(13)
    own[6] = 1.0
    sc = c.cfg.safety
    stop_age = sc.lost_hold_s + 1.5 / sc.lost_brake_mps2
    for age, static in ((0.1, False), (stop_age - 0.1, False), (stop_age + 0.1, True)):
        # 5 m away: its envelope (capped at 4.02 m) never reaches this vehicle, which would stop its growth
        nb = {2: NeighbourState(2, (5.0, 0.0, 0.0), (0.0, 1.5, 0.0), 100.0 - age, NeighbourMode.MISSION)}
        slots, _, _ = c.neighbour_slots(own, nb, 100.0, 0.0)
        centres, radii = c._static
        assert len(radii) == (1 if static else 0)
        if static:
            assert radii[0] == pytest.approx(slots[0][4] + c.cfg.keep_out_margin_m)
            assert centres[0] == pytest.approx(slots[0][0])


def _late(age_s: float, now_s: float = 100.0, received_s: float | None = None):
    from flight.neighbours import NeighbourState

    return {2: NeighbourState(2, (3.0, 0.0, 0.0), (0.0, 1.0, 0.0), now_s - age_s, NeighbourMode.MISSION,
                              received_s=now_s if received_s is None else received_s)}


def test_late_neighbours_slow_the_mission_reference_to_stale_over_age():
    """docs/flight.md#pace: beyond the stale age the reference runs at stale / age of the oldest live
    neighbour (floored at pace_min); it comes back gradually; a lost neighbour (predicted stopped) does not
    slow it."""
    from flight.controller import LATE_MAX_S, PACE_RECOVER_PER_S, ControllerConfig, FlightController

    c = FlightController(ControllerConfig(), nmpc=object())
    own = np.zeros(13)
    own[6] = 1.0
    stale = c.cfg.neighbour_stale_s

    def pace_after(nb, elapsed_s=0.05):
        slots, _, _ = c.neighbour_slots(own, nb, 100.0, 0.0)
        c.update_pace(slots, elapsed_s)
        return c.pace

    assert pace_after(_late(0.05)) == 1.0 and c.stats["paced_ticks"] == 0
    assert pace_after(_late(0.6)) == pytest.approx(stale / 0.6)  # at once
    assert pace_after(_late(0.9)) == pytest.approx(stale / 0.9)
    c.pace = 1.0
    assert pace_after(_late(0.99)) == pytest.approx(max(c.cfg.pace_min, stale / 0.99))
    # lost (its state too old for a slow link): predicted to a stop, age 0 in its slot; the pace recovers
    low = c.pace
    assert pace_after(_late(LATE_MAX_S + 0.5), elapsed_s=0.1) == pytest.approx(low + PACE_RECOVER_PER_S * 0.1)
    for _ in range(40):
        pace_after(_late(0.05))
    assert c.pace == 1.0 and c.stats["paced_ticks"] > 0
    floor = FlightController(ControllerConfig(pace_min=0.5), nmpc=object())
    floor.update_pace(floor.neighbour_slots(own, _late(0.95), 100.0, 0.0)[0], 0.05)
    assert floor.pace == 0.5
    with pytest.raises(ValueError, match="pace_min"):
        ControllerConfig(pace_min=0.0)


def test_only_mission_references_run_on_the_paced_clock():
    from flight.controller import ControllerConfig, FlightController

    c = FlightController(ControllerConfig(), nmpc=object())
    own = np.zeros(13)
    own[6] = 1.0
    assert c.set_subgoal((10.0, 0.0, -2.0), 0.0, own, paced=True)
    slots = c.neighbour_slots(own, _late(0.6), 100.0, 0.0)[0]
    for _ in range(20):  # one second at 20 Hz with a neighbour 0.6 s late: half speed
        c.update_pace(slots, 0.05)
    assert c.reference_time_s(1.0) == pytest.approx(0.5)
    # a new mission subgoal continues on the reference's own clock
    assert c.set_subgoal((12.0, 0.0, -2.0), 1.0, own, paced=True)
    assert c.reference.start_s == pytest.approx(0.5)
    # the landing's, take-off's and braking references run on real time, paced or not
    assert c.set_subgoal((12.0, 0.0, 0.0), 1.0, own)
    c.update_pace(slots, 0.05)
    assert c.reference_time_s(1.05) == 1.05 and c.reference.start_s == 1.0


def test_a_live_neighbours_radius_holds_its_peak_through_the_ages_sawtooth():
    """A late neighbour's age grows until its next beacon lands, then drops: its radius must not follow the
    sawtooth down (a barrier that jumps by 0.3 m each beacon jerked a vehicle into a neighbour), only release
    at RADIUS_RELEASE_MPS; a new flight forgets it."""
    from types import SimpleNamespace

    from flight.controller import RADIUS_RELEASE_MPS, ControllerConfig, FlightController

    c = FlightController(ControllerConfig(), nmpc=SimpleNamespace(w_bar=None))  # reset() clears the warm start
    own = np.zeros(13)
    own[6] = 1.0
    r_old = c.neighbour_slots(own, _late(0.70, now_s=100.0), 100.0, 10.0)[0][0][4]
    r_new = c.neighbour_slots(own, _late(0.60, now_s=100.05), 100.05, 10.05)[0][0][4]
    fresh = c.ecbf.d_eff_m + c.ecbf.age_margin_m(0.60, c.cfg.safety)
    assert r_old > fresh + 0.2
    assert r_new == pytest.approx(r_old - RADIUS_RELEASE_MPS * 0.05)
    # a larger age raises it at once
    assert c.neighbour_slots(own, _late(0.9, now_s=100.1), 100.1, 10.1)[0][0][4] == pytest.approx(
        c.ecbf.d_eff_m + c.ecbf.age_margin_m(0.9, c.cfg.safety))
    c.reset()
    assert c.neighbour_slots(own, _late(0.60, now_s=100.2), 100.2, 10.2)[0][0][4] == pytest.approx(fresh)
