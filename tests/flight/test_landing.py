"""Landing on PX4's rules (flight/landing.py) against the simulator's PX4 v1.16 land detector, in virtual
time with real MAVLink bytes; and the flight lifecycle that never ends a process with the vehicle armed."""

import dataclasses
import math

import numpy as np
import pytest

from flight import quaternion as quat
from flight.controller import Setpoint
from flight.ladder import LadderConfig, Rung
from flight.landing import (
    PROBE_BREAK_S,
    PROBE_FLOOR_UNDER_RATIO,
    PROBE_HELD_TOLERANCE_M,
    PROBE_SINK_MPS,
    ContactProbe,
    Crawl,
    GroundContact,
    LandingConfig,
    LandStage,
    TouchdownDetector,
)
from flight.lifecycle import FlightLifecycle
from flight.link import LandedState
from flight.neighbours import NeighbourMode
from flight.vehicle import FlightSession, Phase
from sim.commander import TEMPORARILY_REJECTED, NavState
from sim.config import load_sim_config
from stress.flight_lockstep import LoopbackFlight, ladder_landing

PORTS = {"bind_base_port": 33200, "send_base_port": 33250, "feed.base_port": 33300}


def harness(realism=True, seed=3):
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": realism, "realism.seed": seed})
    return LoopbackFlight(cfg)


@pytest.fixture(scope="module")
def nmpc():
    """One NMPC build shared by the module's flights."""
    return harness(realism=False).sessions[0].ctrl.nmpc


def fly(nmpc, realism=True, seed=3, alt=2.0):
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": realism, "realism.seed": seed})
    h = LoopbackFlight(cfg, nmpc=nmpc.clone())
    assert h.takeoff(alt)
    h.run_for(1.0)
    return h, h.sessions[0]


def run_lifecycle(h, life, seconds):
    """Step the flight and its lifecycle; every time the lifecycle says 'done' the vehicle is disarmed."""
    for _ in range(int(seconds / h.tick_s)):
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if done:
            assert not h.world.commanders[0].armed
            return True
    return False


def request_land(h, s) -> FlightLifecycle:
    """A stop request through the session's lifecycle, its datagrams delivered: the landing begins."""
    life = FlightLifecycle(s, exit_when_landed=False)
    for d in life.request_stop(h.now_s, "test"):
        h.world.receive(0, d, h.now_s)
    return life


def drift(h, bias_ned_m: np.ndarray, over_s: float) -> None:
    """The estimate's error grows to ``bias_ned_m`` over ``over_s``, as PX4's drifts between take-off and landing
    (a step would be a jump: a position fault, flight.position_fault)."""
    steps = int(over_s / 0.1)
    for k in range(1, steps + 1):
        h.world.endpoints[0].est_bias_ned_m = bias_ned_m * k / steps
        h.run_for(0.1)
    h.run_for(1.0)


@pytest.mark.parametrize("bias_down_m", [0.0, 0.8, -0.8])
def test_landing_completes_on_px4s_detector_with_the_estimate_biased(nmpc, bias_down_m):
    """Ctrl-C's path: the vehicle crawls down, the ground is found from its response, thrust goes to idle,
    PX4's detector (thrust <= MPC_MANTHR_MIN + 0.01) lands it and the disarm is confirmed, with the estimate
    off by +-0.8 m vertically since take-off; true touchdown <= 0.5 m/s."""
    h, s = fly(nmpc)
    drift(h, np.array([0.0, 0.0, bias_down_m]), 4.0)
    life = request_land(h, s)
    assert run_lifecycle(h, life, 40.0), (s.phase, s.landing_stage)
    assert s.phase is Phase.LANDED and s.neighbour_mode() is NeighbourMode.DOWN
    assert h.world.max_touchdown_speed_mps[0] <= 0.5, h.world.max_touchdown_speed_mps
    texts = [e.text for e in s.take_events()]
    assert any("ground contact" in t for t in texts)
    assert not any("PX4's Land" in t for t in texts)  # no handover: our own landing finished it
    c = h.world.commanders[0]
    assert c.landed and not c.armed and c.nav_state is NavState.OFFBOARD


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_landing_finds_the_ground_with_px4s_wandering_vertical_speed(nmpc, seed):
    """The px4-sih estimator profile: PX4's vertical speed estimate wanders by ~0.2 m/s (std) and its height by
    ~0.3 m, also on the ground, so |v_down| < 0.12 m/s rarely holds for 0.3 s there, and once the crawl's
    reference has stopped at its floor no descent was "commanded" any more. On PX4 SIH the contact came 44-50 s
    late, found only by the failure ladder, with the vehicle skidding on the ground at hover thrust in between.
    Seeds 4 and 5 never found it in 60 s with the old detector; now it is found and PX4 lands and disarms."""
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": True, "realism.seed": seed,
                                                    "realism.estimator": "px4-sih"})
    h = LoopbackFlight(cfg, nmpc=nmpc.clone())
    assert h.takeoff(2.0)
    h.run_for(3.0)
    s = h.sessions[0]
    life = request_land(h, s)
    assert run_lifecycle(h, life, 40.0), (s.phase, s.landing_stage)
    texts = [e.text for e in s.take_events()]
    assert any("ground contact" in t for t in texts) and not any("PX4's Land" in t for t in texts)
    assert not any("-> landing:" in t for t in texts)  # found by the landing itself, not by the ladder's rung
    assert s.phase is Phase.LANDED and not h.world.commanders[0].armed


def test_a_20_hz_crawl_holds_its_speed_without_a_vertical_limit_cycle():
    """The laptop swarm's rate (20 Hz, 10 nodes) with the simulator's latency and noise, gusts off. Landing
    speed bounds that bound the plan from stage 2 only, at the crawl speed itself, made a limit cycle here
    (the crawl's true vertical speed swinging +-0.5 m/s, std 0.24 m/s, touchdown 0.62 m/s on this seed). The
    disturbance observer, modelling the thrust as commanded with no motor lag, rang with the loop at its own
    bandwidth (8 rad/s at 20 Hz): std 0.16 m/s here; with the motors' lag in its model, 0.09."""
    from flight.controller import ControllerConfig
    from flight.nmpc import NmpcConfig

    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": True, "realism.gust_sigma_mps": 0.0,
                                                  "realism.seed": 3})
    h = LoopbackFlight(cfg, ControllerConfig(rate_hz=20.0, nmpc=NmpcConfig(nodes=10)), tick_hz=20.0)
    s = h.sessions[0]
    assert h.takeoff(2.0)
    h.run_for(4.0)
    life = request_land(h, s)
    vz, done = [], False
    for _ in range(int(30 / h.tick_s)):
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if s.landing_stage is LandStage.CRAWL:
            vz.append(float(h.world.truth.vel_ned_mps[0, 2]))
        if done:
            break
    assert done and s.phase is Phase.LANDED
    crawl = np.array(vz[30:])  # after the 1.5 s blend from the descent's speed
    assert crawl.std() < 0.12 and crawl.max() < 0.4, (crawl.std(), crawl.max())
    assert h.world.max_touchdown_speed_mps[0] <= 0.5, h.world.max_touchdown_speed_mps


def test_the_old_landing_never_completes_on_the_px4_detector(nmpc):
    """The rule this replaced (0.6 x hover thrust below 0.15 m, disarm only on ON_GROUND) leaves the vehicle
    armed and IN_AIR on the simulator's PX4 land detector, as it did on real PX4 v1.16."""

    class OldLanding(FlightSession):
        def _fly(self, now_s, swarm_now_s, neighbours, budget_s):
            st = self.link.state
            if self.phase is Phase.LANDING and st.pos_ned_m[2] > self._ground_z - 0.15:
                out = [self.link.attitude_setpoint(now_s, self._level_q(), 0.6 * self.ctrl.hover_norm)]
                if st.landed is LandedState.ON_GROUND:
                    out.append(self.link.disarm(now_s))
                return out
            return super()._fly(now_s, swarm_now_s, neighbours, budget_s)

    h, s = fly(nmpc, realism=False)
    s.__class__ = OldLanding
    s.land(h.now_s)
    h.run_for(30.0)
    c = h.world.commanders[0]
    assert h.world.truth.on_ground[0]
    assert c.armed and not c.landed and s.state.landed is LandedState.IN_AIR


def test_a_vehicle_that_will_not_disarm_keeps_the_process_up_and_beaconing(nmpc):
    h, s = fly(nmpc, realism=False)
    c = h.world.commanders[0]
    h.world.params[0].set("COM_DISARM_LAND", -1.0)  # no auto-disarm, and disarm commands refused
    c.disarm = lambda now_s, *, force, reason="command": TEMPORARILY_REJECTED
    life = FlightLifecycle(s, exit_when_landed=True)
    for d in life.request_stop(h.now_s, "test"):
        h.world.receive(0, d, h.now_s)
    assert not run_lifecycle(h, life, 30.0)
    assert c.armed and c.landed and s.phase is Phase.LANDING and s.landing_stage is LandStage.ON_GROUND
    assert s.neighbour_mode() is NeighbourMode.LANDING  # still an obstacle to the others
    texts = [e.text for e in s.take_events()]
    assert sum("disarm sent again" in t for t in texts) >= 5
    assert any("staying up" in t for _, t in life.events)


def test_no_contact_down_to_the_floor_hands_over_to_px4_land_from_a_hover(nmpc):
    """An estimate 2.5 m too low (beyond the budget): the crawl reaches its floor in the air, brakes to a
    hover and hands over to PX4's Land; PX4 lands and disarms; the beacon is non-cooperative meanwhile."""
    h, s = fly(nmpc, realism=False, alt=3.0)
    drift(h, np.array([0.0, 0.0, 2.5]), 5.0)
    life = FlightLifecycle(s, exit_when_landed=True)
    for d in life.request_stop(h.now_s, "test"):
        h.world.receive(0, d, h.now_s)
    assert h.run_for(40.0, lambda: s.phase is Phase.EXTERNAL)
    assert s.px4_landing and s.neighbour_mode() is NeighbourMode.FALLBACK
    assert np.linalg.norm(s.state.vel_ned_mps) <= 0.25
    assert run_lifecycle(h, life, 40.0)
    assert any("last resort" in e.text for e in s.take_events())


def test_a_crawl_whose_contact_is_never_found_hands_over_to_px4_land_in_bounded_time(nmpc):
    """The vehicle stands on the ground and the contact test never fires (as on a loaded host, 2026-12-24: armed at
    crawl thrust for 70 s until killed). The leash keeps the crawl's reference just below the estimate, so its floor
    is never reached; the crawl's time bound ends it: PX4's Land takes the vehicle and disarms it."""
    h, s = fly(nmpc, realism=False)
    s._touchdown.update = lambda *a, **k: False  # the contact missed, whatever the vehicle does
    life = request_land(h, s)
    lc = s.cfg.landing
    bound_s = (2.0 + lc.vertical_budget_m + lc.floor_margin_m) / lc.crawl_speed_mps + lc.crawl_overtime_s + 10.0
    assert h.run_for(bound_s, lambda: s.phase is Phase.EXTERNAL), (s.phase, s.landing_stage)
    assert run_lifecycle(h, life, 40.0)
    texts = [e.text for e in s.take_events()]
    assert any("longer than the way to its floor takes" in t for t in texts), texts
    assert any("last resort" in t for t in texts), texts


def test_a_plan_whose_thrust_settles_over_the_contact_ratio_on_the_ground_still_lands(nmpc):
    """On the ground the plan's thrust can settle at 0.61-0.68 x hover, over the contact test's 0.6 (duplicate,
    circle, seed 2169, vehicle 4: 20 s standing at it, then PX4's Land; a CI run of the 4-namespace mission the
    same). Here the plan is held at 0.66 x hover on the ground: the contact probe lowers it and the vehicle lands
    and disarms under the daemon's control. Without the probe this ends in PX4's Land (the crawl's time bound)."""
    h, s = fly(nmpc, realism=False)
    ctrl, orig = s.ctrl, s.ctrl.limit_sink
    held = 0.66 * ctrl.hover_norm

    def settled(sp, x):  # the plan's vertical thrust, standing on the ground, no lower than `held`
        sp = orig(sp, x)
        if h.world.truth.on_ground[0] and s.landing_stage is LandStage.CRAWL:
            return ctrl._with_vertical_thrust(sp, x, max(held, sp.thrust_norm))
        return sp

    ctrl.limit_sink = settled
    life = request_land(h, s)
    assert run_lifecycle(h, life, 40.0), (s.phase, s.landing_stage)
    assert s.phase is Phase.LANDED and not s.px4_landing
    assert h.world.max_touchdown_speed_mps[0] <= 0.5
    texts = [e.text for e in s.take_events()]
    assert any("ground contact" in t for t in texts) and not any("last resort" in t for t in texts), texts
    assert any("lowering the thrust to find the ground" in t for t in texts), texts  # the probe says so


def test_the_contact_probe_lowers_the_cap_only_after_the_crawl_has_been_held_at_its_leash_for_long():
    lc = LandingConfig()
    p = ContactProbe(lc)
    held, wait, hover = lc.crawl_leash_m - PROBE_HELD_TOLERANCE_M / 2, lc.probe_after_s, 0.5
    floor = (lc.contact_thrust_ratio - PROBE_FLOOR_UNDER_RATIO) * hover
    assert p.update(0.0, held, 0.0, 0.34, hover) == math.inf  # held, but not for long yet (a gust can hold it)
    assert p.update(wait - 0.1, held, 0.0, 0.34, hover) == math.inf and not p.engaged
    assert p.update(wait, held, 0.0, 0.34, hover) == pytest.approx(0.34)  # from the present vertical thrust
    assert p.engaged
    assert p.update(wait + 0.2, held, 0.0, 0.40, hover) == pytest.approx(0.34 - lc.probe_rate_per_s * hover * 0.2)
    # sinking (the estimate's speed): lifted while it lasts, its level kept
    assert p.update(wait + 0.3, held, PROBE_SINK_MPS + 0.05, 0.40, hover) == math.inf
    assert p.update(wait + 0.4, held, 0.0, 0.40, hover) == pytest.approx(0.34 - lc.probe_rate_per_s * hover * 0.4)
    assert p.update(wait + 10.0, held, 0.0, 0.40, hover) == pytest.approx(floor)  # no lower than a contact needs
    assert p.update(wait + 10.1, held, 0.0, 0.20, hover) == pytest.approx(0.20)  # the plan's own lower thrust
    moved = lc.crawl_leash_m - 2 * PROBE_HELD_TOLERANCE_M
    # out of the window for less than PROBE_BREAK_S (the estimate's noise): the cap stays
    assert p.update(wait + 10.2, moved, 0.1, 0.20, hover) == pytest.approx(0.20)
    assert p.update(wait + 10.2 + 0.9 * PROBE_BREAK_S, moved, 0.1, 0.20, hover) == pytest.approx(0.20)
    assert p.update(wait + 10.2 + PROBE_BREAK_S, moved, 0.1, 0.3, hover) == math.inf  # it went down: let go
    assert not p.engaged
    t = wait + 10.3 + PROBE_BREAK_S
    assert p.update(t, held, 0.0, 0.3, hover) == math.inf  # and the wait starts again
    assert p.update(t + wait, held, 0.0, 0.3, hover) == pytest.approx(0.3)
    assert p.update(t + wait + 0.2, held, 0.0, math.nan, hover) == math.inf


def test_a_noisy_estimate_that_leaves_the_held_window_for_a_tick_now_and_then_does_not_restart_the_probe():
    """Loss, zone, seed 4428, vehicle 2 (mocap): on the ground the estimate's noise moved the crawl's lag out of
    the 5-cm window for one tick every second or two, the 5-s wait restarted each time and never completed, and the
    landing ended in PX4's Land. Here the lag reads out of the window for one 20-Hz tick in every 30."""
    lc = LandingConfig()
    p = ContactProbe(lc)
    held, dip, hover = lc.crawl_leash_m, lc.crawl_leash_m - 0.06, 0.5
    ticks = int(2 * lc.probe_after_s * 20)
    for k in range(ticks):
        p.update(k * 0.05, dip if k % 30 == 29 else held, 0.0, 0.33, hover)
    assert p.engaged and p.cap_norm < 0.33


def test_the_vertical_thrust_cap_keeps_the_setpoints_horizontal_part(nmpc):
    from flight import quaternion as quat
    from flight.controller import Setpoint
    from flight.ladder import Rung
    ctrl = harness(realism=False).sessions[0].ctrl
    q = quat.from_euler(math.radians(10.0), 0.0, 0.3)
    sp = Setpoint("attitude", q, np.zeros(3), 0.5, Rung.NOMINAL, True, 0.0)
    x = np.zeros(13)
    x[6] = 1.0
    ctrl.vertical_thrust_cap_norm = 0.3
    out = ctrl.cap_vertical_thrust(sp, x)
    f_in, f_out = -quat.body_z_ned(q) * 0.5, -quat.body_z_ned(out.q_nb) * out.thrust_norm
    assert f_out[2] == pytest.approx(-0.3) and f_out[:2] == pytest.approx(f_in[:2])
    assert quat.to_euler(out.q_nb)[2] == pytest.approx(0.3)
    ctrl.vertical_thrust_cap_norm = 0.6  # over the setpoint's: unchanged
    assert ctrl.cap_vertical_thrust(sp, x) is sp


@pytest.mark.parametrize("seed", [2, 3])
def test_the_ladders_landing_touches_down_under_half_a_metre_per_second_in_gusts(seed):
    """At 25 Hz the LANDING rung's speed loop (gains 2 and 6, no disturbance term) swung between 0.3 m/s up and
    0.8 m/s down in gusts and touched the ground at 0.56 and 0.89 m/s on these seeds; now it meets the observer's
    disturbance and is damped (0.39, 0.34). Its contact is found by the landing itself, and PX4 lands and disarms."""
    r = ladder_landing(seed, 25.0)
    assert r.end == Phase.LANDED.value and not r.armed, (r.end, r.texts[-5:])
    assert r.contact_found and not r.px4_land
    assert r.touchdown_max_mps <= 0.5, r.record()


def test_the_ladders_landing_finds_the_ground_when_the_host_skips_slots():
    """A loaded host skips three slots in four (the controller configured for 100 Hz, ticking at 25): the descent's
    integral ran per tick, not per second, so on the ground the thrust fell four times too slowly, the contact was
    never found and the crawl's time bound handed the vehicle to PX4's Land (as in a loaded CI run, 2026-12-24).
    Integrated over the time that passed, the ground is found within seconds and our own landing ends it (22 s
    after the fault began, against 38 s before)."""
    r = ladder_landing(2, 100.0, skip_slots=3)
    assert r.end == Phase.LANDED.value and not r.armed, (r.end, r.texts[-5:])
    assert r.contact_found and not r.px4_land
    # the ladder's way to its landing rung, the descent from 2 m at the crawl's speed, and 10 s on the ground
    bound_s = LadderConfig().brake_s + 2.0 / LandingConfig().crawl_speed_mps + 10.0
    assert r.to_disarm_s <= bound_s, (r.to_disarm_s, bound_s)


def test_stop_before_the_link_is_up_ends_at_once(nmpc):
    h = harness(realism=False)
    life = FlightLifecycle(h.sessions[0], exit_when_landed=False)
    life.request_stop(0.0, "test")
    assert life.step(0.01) == ([], True)
    assert "before the vehicle's link" in life.state.exit_reason


def test_touchdown_detector_needs_descent_low_thrust_and_no_sinking():
    d = TouchdownDetector(LandingConfig())
    t = 0.0
    for _ in range(200):  # crawling in free air near hover thrust, the speed estimate off to "not sinking"
        t += 0.01
        assert not d.update(t, 0.0, 0.42, 0.49, True)
    for _ in range(200):  # supported at low thrust, but no descent asked for (a hover over a table is no landing)
        t += 0.01
        assert not d.update(t, 0.0, 0.2, 0.49, False)
    # on the ground, PX4's estimated vertical speed wandering by +-0.3 m/s: held for contact_s = 1 s without a break
    hits = [d.update(t + 0.01 * k, 0.3 * math.sin(k / 7.0), 0.2, 0.49, True) for k in range(1, 120)]
    assert not any(hits[:99]) and all(hits[100:])
    d.reset()
    for k in range(150):  # free air at that thrust: sinking past fall_speed within a tenth of a second
        t += 0.01
        assert not d.update(t, 0.2 + 4.9 * 0.01 * k - 0.4, 0.2, 0.49, True)  # even with the estimate 0.4 m/s low
    # what failed, by test, since the reset: the event that gives up on the contact says it
    assert d.failed_ticks["sinking"] > 100 and d.failed_ticks["thrust"] == d.failed_ticks["no descent"] == 0
    assert "sinking" in d.why_not() and "thrust 0.20" in d.why_not()
    d.reset()
    assert d.why_not() == "the test never failed"
    assert not d.update(t + 0.01, 0.0, 0.42, 0.49, True)
    assert d.failed_ticks["thrust"] == 1 and "0.6 x hover = 0.29" in d.why_not()


def test_ground_contact_needs_a_still_vehicle_asked_down_at_low_thrust_and_ends_when_it_moves():
    lc = LandingConfig()
    g, hover, low = GroundContact(lc), 0.49, 0.3
    assert low <= lc.ground_thrust_ratio * hover
    still = np.array([0.1, -0.1, 0.1])
    t = 0.0
    for _ in range(100):  # near hover thrust (a crawl held up in the air), not asked down, moving: never
        t += 0.01
        assert not g.update(t, still, 0.45, hover, True)
        assert not g.update(t, still, low, hover, False)
        assert not g.update(t, np.array([0.3, 0.0, 0.0]), low, hover, True)
        assert not g.update(t, np.array([0.0, 0.0, -0.3]), low, hover, True)
        assert not g.update(t, np.array([math.nan, 0.0, 0.0]), low, hover, True)
    hits = [g.update(t + 0.01 * k, still, low, hover, True) for k in range(1, 40)]
    k_on = round(lc.ground_contact_s / 0.01)
    assert not any(hits[:k_on - 1]) and all(hits[k_on:]) and g.level
    t += 0.4
    assert g.level_for_s(t) == pytest.approx(0.4 - lc.ground_contact_s, abs=0.02)
    # level: the estimate's noise on the ground (up to twice the entry speed) and a thrust up to hover keep it
    assert g.update(t + 0.01, np.array([0.3, 0.3, 0.0]), 0.9 * hover, hover, True)
    # over hover (the plan means to climb) ends it, and so does moving at twice the entry speed, or no descent
    assert not g.update(t + 0.02, still, 1.05 * hover, hover, True) and g.level_for_s(t) == 0.0
    for end in ((2.1 * lc.ground_still_mps, 0.0, low, True), (0.0, 0.0, low, False)):
        [g.update(t + 0.03 + 0.01 * k, still, low, hover, True) for k in range(40)]
        assert g.level
        v = np.array([end[0], end[1], 0.0])
        assert not g.update(t + 0.5, v, end[2], hover, end[3]) and not g.level


def test_on_the_ladders_landing_ground_contact_needs_the_height_to_stop_falling_not_low_thrust():
    """The failure ladder's landing holds its thrust near hover on the ground (the sideways part it keeps for the
    observer's wound-up "wind"), so there the thrust is not judged; a descent at the crawl's 0.15 m/s, slower
    than the still speed, must not pass for standing still."""
    lc = LandingConfig()
    g, hover, t, z = GroundContact(lc), 0.49, 0.0, -1.0
    down = np.array([0.0, 0.0, lc.crawl_speed_mps])
    for _ in range(400):  # 4 s descending at the crawl's speed, at hover thrust: never level
        t += 0.01
        z += lc.crawl_speed_mps * 0.01
        assert not g.update(t, down, hover, hover, True, z_ned_m=z, judge_thrust=False)
    t0 = t
    hits = [g.update(t0 + 0.01 * k, np.zeros(3), hover, hover, True, z_ned_m=z, judge_thrust=False)
            for k in range(1, 200)]
    # the still window runs from where the height last fell by ground_sink_m (at most that at the crawl's speed
    # before the stop)
    k_on = round(lc.ground_contact_fallback_s / 0.01)
    k_early = round(lc.ground_sink_m / lc.crawl_speed_mps / 0.01)
    assert not any(hits[:k_on - k_early - 1]) and all(hits[k_on + 1:])
    # the same thrust with the thrust judged (the NMPC's crawl): no contact
    assert not GroundContact(lc).update(t0, np.zeros(3), hover, hover, True, z_ned_m=z)
    # no height known: never on this path
    g.reset()
    assert not any(g.update(t0 + 0.01 * k, np.zeros(3), hover, hover, True, judge_thrust=False) for k in range(300))


def test_level_flight_keeps_the_vertical_thrust_and_sends_attitude_whatever_the_output(nmpc):
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": False})
    ctrl = LoopbackFlight(cfg, nmpc=nmpc.clone()).sessions[0].ctrl
    tilted = quat.from_euler(math.radians(20.0), 0.0, 0.7)
    x = np.zeros(17)
    x[6:10] = tilted
    for kind in ("attitude", "rates"):
        sp = Setpoint(kind, tilted, np.array([0.3, 0.0, 0.0]), 0.5, Rung.NOMINAL, True, 0.001)
        lv = ctrl.levelled(sp, x)
        assert lv.kind == "attitude" and lv.rung is Rung.NOMINAL and lv.solved
        assert quat.body_z_ned(lv.q_nb)[2] == pytest.approx(1.0)
        assert quat.to_euler(lv.q_nb)[2] == pytest.approx(0.7)
        assert lv.thrust_norm == pytest.approx(0.5 * math.cos(math.radians(20.0)))
    assert ctrl.barrier_clearance_m(np.zeros(3)) == math.inf  # no neighbours yet
    ctrl._last_neighbours = (np.array([[3.0, 0.0, -1.0]]), np.zeros((1, 3)), np.array([2.5]))
    ctrl.planar_neighbours = True
    assert ctrl.barrier_clearance_m(np.zeros(3)) == pytest.approx(0.5)
    ctrl.planar_neighbours = False
    assert ctrl.barrier_clearance_m(np.zeros(3)) == pytest.approx(math.sqrt(10.0) - 2.5)


def test_a_level_ground_contact_starts_the_contact_probe_early():
    lc = LandingConfig()
    p, hover = ContactProbe(lc), 0.5
    held = lc.crawl_leash_m - PROBE_HELD_TOLERANCE_M / 2
    assert p.update(0.0, held, 0.0, 0.45, hover, 0.0) == math.inf
    assert p.update(0.5, held, 0.0, 0.45, hover, lc.ground_probe_after_s - 0.1) == math.inf  # not level long yet
    assert p.update(0.6, held, 0.0, 0.45, hover, lc.ground_probe_after_s) == pytest.approx(0.45)
    assert p.engaged and lc.ground_probe_after_s < lc.probe_after_s


def test_a_crawl_standing_on_the_ground_flies_level_instead_of_winding_its_tilt_up(nmpc):
    """Standing on the ground with its crawl's reference 0.3 m off (PX4's estimate drifts there), the plan tilts to
    move, nothing moves, the observer reads a wind against the tilt and the plan tilts further: on the simulator's
    ground (PX4 SIH's: the vehicle turns freely on it) the vehicle stood at the crawl's 15 deg bound until its
    contact was found, and in the fig5 swarm (px4-sih, circle, validation seed 1005) hopped off at 0.9 m/s. It
    flies level once the ground holds it (GroundContact), and still lands and disarms."""
    h, s = fly(nmpc, realism=False)
    life = request_land(h, s)
    t_ground, tilts = None, []
    for _ in range(int(40.0 / h.tick_s)):
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if done:
            break
        if t_ground is None and h.world.truth.on_ground[0] and s.landing_stage is LandStage.CRAWL:
            t_ground = h.now_s
            crawl = s._landing.crawl
            moved = dataclasses.replace(crawl, p0_ned_m=crawl.p0_ned_m + np.array([0.3, 0.0, 0.0]))
            s._landing.crawl = moved
            s.ctrl.set_reference(moved)
        if t_ground is not None and s.landing_stage is LandStage.CRAWL and h.now_s - t_ground >= 1.0:
            q = h.world.q_nb(0)
            tilts.append(math.degrees(math.acos(min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)))))
    assert t_ground is not None and done and s.phase is Phase.LANDED
    assert tilts and max(tilts) <= 2.0, max(tilts)  # on the old rule: 15 deg from 0.5 s to the contact
    assert s.level_ticks > 0 and h.world.max_touchdown_speed_mps[0] <= 0.5
    texts = [e.text for e in s.take_events()]
    assert any("ground contact, flying level" in t for t in texts)


@pytest.mark.parametrize("seed", [3, 4])
def test_a_crawl_in_a_steady_wind_flies_on_the_nmpc_not_the_ladder(nmpc, seed):
    """A steady 3 m/s wind tilts the hover 10-13 deg; with the crawl's 15 deg bound counted from level the plan had
    no room to brake, and every crawl fell to the failure ladder (214-376 fallback ticks in one landing). The bound
    grows by what the steady wind needs past landing.crawl_wind_tilt_free_deg."""
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": True, "realism.seed": seed,
                                                    "realism.wind_mean_ned_mps": (3.0, 0.0, 0.0),
                                                    "realism.gust_sigma_mps": 0.0})
    h = LoopbackFlight(cfg, nmpc=nmpc.clone())
    assert h.takeoff(2.0)
    h.run_for(3.0)
    s = h.sessions[0]
    life = request_land(h, s)
    crawl_fallback = 0
    for _ in range(int(40.0 / h.tick_s)):
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if s.landing_stage is LandStage.CRAWL and s.last_setpoint is not None and not s.last_setpoint.solved:
            crawl_fallback += 1
        if done:
            break
    assert done and s.phase is Phase.LANDED
    assert crawl_fallback <= 10, crawl_fallback
    assert h.world.max_touchdown_speed_mps[0] <= 0.5
    assert any("for a steady wind" in e.text for e in s.take_events())


def test_crawl_reference_blends_to_constant_speed_and_stops_at_its_floor():
    c = Crawl.plan(10.0, [1.0, 2.0, -2.0], 0.5, 0.3, floor_z_ned_m=1.5)
    p, v, a = c.sample(np.array([10.0, 10.0 + c.blend_s, 12.0, 100.0]))
    assert v[0, 2] == pytest.approx(0.5) and v[1, 2] == pytest.approx(0.3) and v[2, 2] == pytest.approx(0.3)
    assert np.all(p[:, :2] == [1.0, 2.0]) and p[3, 2] == 1.5 and v[3, 2] == 0.0
    assert abs(a[0, 2]) < 1e-9 and c.reached_floor(100.0) and not c.reached_floor(11.0)


def test_a_crawl_held_back_waits_for_its_vehicle_at_the_leash():
    c = Crawl.plan(10.0, [1.0, 2.0, -2.0], 0.2, 0.2, floor_z_ned_m=1.5)
    assert c.leashed(11.0, -2.0, 0.25) is c  # 0.2 m below the vehicle: within the leash
    held = c.leashed(20.0, -2.0, 0.25)  # the reference 1.8 m below a vehicle that stayed at -2.0
    p, v, _ = held.sample(np.array([20.0, 21.0]))
    assert p[0, 2] == pytest.approx(-1.75, abs=1e-6) and v[0, 2] == pytest.approx(0.2)
    assert p[1, 2] == pytest.approx(-1.55, abs=1e-6)  # and goes on at the crawl's speed
    assert held.floor_z_ned_m == c.floor_z_ned_m and np.all(held.p0_ned_m == c.p0_ned_m)


def test_the_crawl_reference_stays_within_its_leash_on_px4s_estimate(nmpc):
    """px4-sih seed 1036: the crawl was held up ~0.7 m (the failure ladder braked on a velocity 0.4 m/s off)
    and without the leash its reference ran 1.6 m below the vehicle, which then caught up at the plan's
    down-speed bound and touched down at 0.8 m/s."""
    cfg = load_sim_config(vehicles=1, **PORTS, **{"realism.enabled": True, "realism.seed": 1036,
                                                    "realism.estimator": "px4-sih"})
    h = LoopbackFlight(cfg, nmpc=nmpc.clone())
    s = h.sessions[0]
    assert h.takeoff(2.0)
    h.run_for(3.0)
    life = request_land(h, s)
    ahead = []
    for _ in range(int(40 / h.tick_s)):
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if s.landing_stage is LandStage.CRAWL:
            ahead.append(float(s.ctrl.reference.sample(h.now_s)[0][0, 2] - s.link.state.pos_ned_m[2]))
        if done:
            break
    assert done and not h.world.commanders[0].armed
    assert len(ahead) > 100 and max(ahead) <= s.cfg.landing.crawl_leash_m + 0.05


def test_only_the_crawl_bounds_the_plans_up_north_and_east_speeds_and_its_tilt(nmpc):
    """The session hands the crawl's bounds from its landing config to the controller while it crawls, and
    none in flight: a climb, a sideways dash or a 30 deg tilt stays open to a vehicle in the air."""
    h, s = fly(nmpc, realism=False)
    c = s.ctrl
    lc = s.cfg.landing
    h.run_for(0.5)
    assert (c.v_up_max_mps, c.v_planar_max_mps, c.tilt_max_deg) == (math.inf, math.inf, math.inf)
    life = request_land(h, s)
    seen = set()
    for _ in range(int(30 / h.tick_s)):
        crawling = s.landing_stage is LandStage.CRAWL  # the stage this tick is flown in
        h.step()
        out, done = life.step(h.now_s)
        for d in out:
            h.world.receive(0, d, h.now_s)
        if crawling:
            seen.add((c.v_up_max_mps, c.v_planar_max_mps, c.tilt_max_deg, c.planar_neighbours))
        if done:
            break
    # and the barriers stay 3-D (docs/flight.md#landing-neighbours)
    assert seen == {(lc.crawl_climb_max_mps, lc.crawl_planar_speed_mps, lc.crawl_tilt_max_deg, False)}


@pytest.mark.parametrize("bad", [{"crawl_speed_mps": 0.7}, {"idle_thrust_norm": 0.2}, {"contact_thrust_ratio": 0.9},
                                 {"crawl_climb_max_mps": -0.1}, {"crawl_planar_speed_mps": 0.0},
                                 {"crawl_leash_m": 0.05}, {"probe_rate_per_s": 0.0},
                                 {"probe_after_s": -1.0}, {"ground_thrust_ratio": 0.5}, {"ground_thrust_ratio": 1.0},
                                 {"ground_still_mps": 0.0}, {"ground_contact_s": 2.0},
                                 {"ground_level_clearance_m": -0.1}, {"ground_probe_after_s": -1.0},
                                 {"crawl_wind_tilt_free_deg": -1.0}, {"ground_contact_fallback_s": 0.1},
                                 {"ground_sink_m": 0.5}])
def test_landing_config_refuses_unsafe_values(bad):
    with pytest.raises(ValueError):
        LandingConfig(**bad)
