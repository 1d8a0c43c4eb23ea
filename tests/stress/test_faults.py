"""Fault timelines in the lockstep harness (the faults issue's scenarios 1 and 2, short forms)."""

import pytest

from flight.neighbours import NeighbourMode
from flight.vehicle import Phase
from sim.commander import NavState
from stress.harness import LockstepSwarm
from stress.scenario import load_scenario

SHORT = ["agents=4", "seeds=1", "tasks=[\"circle\"]", "time_limit_s=12", "compute=zero"]


def test_a_frozen_daemon_is_held_by_px4_avoided_and_never_takes_its_vehicle_back():
    sc = load_scenario("freeze-one", [*SHORT, "timeline=[{after_active_s = 1.0, event = \"freeze\", vehicle = 2, "
                                              "duration_s = 5.0}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    offboard_after_resume = False
    while h.step():
        resumed = any(e["event"] == "resume" for e in h.fault_log)
        c = h.world.commanders[1]
        if resumed and c.nav_state is NavState.OFFBOARD and c.armed:  # (PX4 shows OFFBOARD again once disarmed)
            offboard_after_resume = True
    r = h.result(1.0)
    assert [e["event"] for e in r["faults_injected"]] == ["freeze", "resume"]
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    # the sink limit's budget is 0.4 m without disturbances; the realism profile's gusts (1 m/s) add to it
    # (docs/flight.md#frozen-companion states the measured loss)
    assert r["fault_height_loss_m"]["2"] < 1.0 and r["fault_touched_ground"] == []
    assert not offboard_after_resume  # PX4 holds it; the resumed daemon never re-enters OFFBOARD by itself
    assert h.sessions[1].phase in (Phase.EXTERNAL, Phase.LANDED)


def test_a_killed_daemon_stays_an_obstacle_and_its_goal_is_reported():
    sc = load_scenario("kill-one", [*SHORT, "timeline=[{after_active_s = 1.0, event = \"kill\", vehicle = 2}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    r = h.run()
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    # the others saw its liveliness go and kept it as an obstacle
    kept = [e["text"] for a in h.agents if a.cfg.id != 2 for e in a.report.events
            if e["kind"] == "neighbour" and "vehicle 2 left" in e["text"]]
    assert kept and all("obstacle" in t for t in kept)
    assert h.world.commanders[1].nav_state is NavState.AUTO_LOITER  # PX4's Hold flies it
    if not r["all_covered"]:
        assert r["uncovered_at_end"] and all(u["nearest_m"] >= 0.2 for u in r["uncovered_at_end"])


def test_a_timeline_event_for_a_vehicle_that_does_not_exist_is_one_line():
    from agent.configtree import ConfigError

    with pytest.raises(ConfigError, match="vehicle 7 is not one of 1..4"):
        load_scenario("kill-one", [*SHORT, "timeline=[{after_active_s = 1.0, event = \"kill\", vehicle = 7}]"])


def test_a_partition_cuts_every_link_between_the_halves_and_heals():
    sc = load_scenario("partition", [*SHORT, "timeline=[{after_active_s = 1.0, event = \"partition\", "
                                              "side = [1, 2], duration_s = 3.0}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    ages_during, ages_after, held_during = [], [], set()
    while h.step():
        events = [e["event"] for e in h.fault_log]
        if events == ["partition"]:
            held_during |= {a.cfg.id for a in h.agents if a.silence_hold}
        view = h.agents[0].neighbours.latest().get(3)  # vehicle 1's view of vehicle 3, across the cut
        if view is None:
            continue
        age = h.now_s - view.stamp_s
        if events == ["partition"]:
            ages_during.append(age)
        elif "heal" in events:
            ages_after.append(age)
    r = h.result(1.0)
    assert [e["event"] for e in r["faults_injected"]] == ["partition", "heal"]
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    assert r["messages_cut"] > 0
    assert max(ages_during) > 2.5  # nothing crossed: vehicle 3's state aged through the cut
    assert ages_after and min(ages_after) < 0.2 and ages_after[-1] < 0.2  # and was fresh again after the heal
    # each side saw the other's liveliness go after the lease and come back at the heal
    texts = [e["text"] for e in h.agents[0].report.events if e["kind"] == "neighbour"]
    assert any("vehicle 3 left" in t for t in texts) and any("vehicle 3 back" in t for t in texts)
    assert not any("vehicle 2 left" in t for t in texts)  # its own side stayed connected
    assert "external" not in r["phases_at_end"]  # nobody was handed to PX4: the swarm flew on
    # 2 of 3 neighbours silent on both sides: every vehicle held (agent.silence) and went on after the heal
    assert held_during == {1, 2, 3, 4} and r["silence_holds"] >= 4
    assert not any(a.silence_hold for a in h.agents)


@pytest.mark.parametrize("event, message", [
    ("{after_active_s = 1.0, event = \"partition\", duration_s = 3.0}", "names its vehicles in side"),
    ("{after_active_s = 1.0, event = \"partition\", side = [1], vehicle = 1, duration_s = 3.0}",
     "names its vehicles in side"),
    ("{after_active_s = 1.0, event = \"partition\", side = [1]}", "a partition needs duration_s"),
    ("{after_active_s = 1.0, event = \"partition\", side = [1, 9], duration_s = 3.0}", "vehicle 9 is not one of"),
    ("{after_active_s = 1.0, event = \"kill\", side = [1]}", "side is for a partition"),
    ("{after_active_s = 1.0, event = \"kill\"}", "a kill needs vehicle"),
])
def test_timeline_mistakes_are_one_line(event, message):
    from agent.configtree import ConfigError

    with pytest.raises(ConfigError, match=message):
        load_scenario("partition", [*SHORT, f"timeline=[{event}]"])


@pytest.mark.parametrize("cut_s", [0.5, 3.0])
def test_a_lost_mavlink_link_leaves_the_vehicle_to_px4s_hold_never_rearmed_or_retaken(cut_s):
    sc = load_scenario("link-loss", [*SHORT, f"timeline=[{{after_active_s = 1.0, event = \"link-loss\", "
                                              f"vehicle = 2, duration_s = {cut_s}}}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    arms, armed_before, offboard_after_cut = 0, False, False
    while h.step():
        c = h.world.commanders[1]
        arms += int(c.armed and not armed_before)
        armed_before = c.armed
        if h.fault_log and c.armed and c.nav_state is NavState.OFFBOARD and \
                h.now_s > h.fault_log[0]["t_s"] + cut_s + 1.0:
            offboard_after_cut = True
    r = h.result(1.0)
    assert [e["event"] for e in r["faults_injected"]] == ["link-loss", "link-back"]
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    assert arms == 1 and not offboard_after_cut  # armed once, on the ground; PX4 keeps it after the cut
    assert r["fault_touched_ground"] == [] and r["fault_height_loss_m"]["2"] < 1.0
    assert r["phases_at_end"][1] in ("external", "landed")


@pytest.mark.parametrize("event, lands_itself", [
    ("{after_active_s = 1.0, event = \"estimate-jump\", vehicle = 2, offset_m = [2.0, 0.0, 0.0]}", True),
    ("{after_active_s = 1.0, event = \"estimate-freeze\", vehicle = 2}", False),
])
def test_a_frozen_or_jumping_estimate_is_a_position_fault_the_vehicle_lands_from(event, lands_itself):
    from flight.neighbours import NeighbourMode

    sc = load_scenario("estimate-fault", [*SHORT, f"timeline=[{event}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    flagged = False
    while h.step():
        view = h.agents[0].neighbours.latest().get(2)
        flagged |= view is not None and view.mode is NeighbourMode.POSITION_FAULT
    r = h.result(1.0)
    s = h.sessions[1]
    assert s.position_fault and ("jumped" in s.position_fault if lands_itself else "frozen" in s.position_fault)
    assert flagged  # the neighbours saw it flagged (and give it full responsibility: not a MISSION beacon)
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    assert not h.world.commanders[1].armed and r["fault_touched_ground"] == [2]  # down and disarmed
    # but where it came down is not known: it still beacons its last good sample, flagged, not "down"
    assert s.neighbour_mode() is NeighbourMode.POSITION_FAULT
    # a jump lands under the velocity loop (docs/faults.md states the touchdown speeds); a freeze leaves it
    # to PX4's Land (the simulator's touches down at about 0.7 m/s, plus the gusts)
    assert r["fault_touchdown_mps"]["2"] < 1.2
    assert (s.phase is Phase.LANDED) == lands_itself
    assert s.px4_landing != lands_itself


def test_late_beacons_slow_the_swarm_and_keep_it_apart():
    """Scenario 5 (0.6 s on every beacon, the barrier's own inputs): every vehicle sees its neighbours late,
    flies its mission reference at the pace stale / age (docs/flight.md#pace), and nobody comes within d_safe."""
    sc = load_scenario("beacon-delay", [*SHORT, "delays_total_s=[0.0]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    paces = []
    while h.step():
        paces.append([s.ctrl.pace for s in h.sessions])
    r = h.result(1.0)
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    stale = h.sessions[0].ctrl.cfg.neighbour_stale_s
    for i, s in enumerate(h.sessions):
        assert s.ctrl.stats["paced_ticks"] > 0
        # the beacons are 0.6-0.7 s old when they are read (the beacon period on top of the delay)
        assert min(p[i] for p in paces) == pytest.approx(stale / 0.7, abs=0.06)


# a clock 1 s behind lands as one 1 s ahead does; CI keeps the one ahead (it also meets stamps from the future)
@pytest.mark.parametrize("offset_s, lands", [(1.0, True), pytest.param(-1.0, True, marks=pytest.mark.full),
                                             (0.03, False)])
def test_a_clock_that_steps_in_flight_is_found_flown_non_cooperative_and_landed_beyond_the_limit(offset_s, lands):
    """docs/faults.md scenario 11: one daemon's swarm clock steps in flight. It finds that its own clock is the odd
    one and says so in its beacons (FALLBACK: the others take full responsibility); 1 s off it lands. The others
    read its beacons on their own clocks, so it is never "lost" or "from the future" to them."""
    sc = load_scenario("clock-skew", [*SHORT, "timeline=[{after_active_s = 1.0, event = \"clock-skew\", vehicle = 2, "
                                               f"offset_s = {offset_s}}}]"])
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    seen_as, ages, rejected_2s_after = set(), [], None
    while h.step():
        if h.fault_log:
            view = h.agents[0].neighbours.latest().get(2)  # vehicle 1's view of the skewed vehicle 2
            if view is not None:
                seen_as.add(view.mode)
                ages.append(h.now_s - view.stamp_s)
            if rejected_2s_after is None and h.now_s >= h.fault_log[0]["t_s"] + 2.0:
                rejected_2s_after = sum(h.agents[0].neighbours.rejected.counts.values())
    r = h.result(1.0)
    assert [e["event"] for e in r["faults_injected"]] == ["clock-skew"]
    assert r["violation_steps"] == 0 and r["min_separation_m"] >= 0.5, r
    skewed = h.agents[1]
    texts = [e["text"] for e in skewed.report.events if e["kind"] == "clock"]
    assert any("this daemon's swarm clock is" in t for t in texts), skewed.report.events[-5:]
    assert NeighbourMode.FALLBACK in seen_as  # the others gave it full responsibility
    assert max(ages[20:]) < 0.3  # read on vehicle 1's clock: fresh, neither 1 s old nor from the future
    # until the first ping/pong after the step tells it, a clock ahead looks like stamps from the future; never after
    assert sum(h.agents[0].neighbours.rejected.counts.values()) == rejected_2s_after <= 20
    others = [e["text"] for a in h.agents if a.cfg.id != 2 for e in a.report.events if e["kind"] == "clock"]
    assert not any("this daemon's" in t for t in others)  # nobody else thinks its own clock is off
    if lands:
        assert any("leaving the mission to land" in t for t in texts)
        assert h.sessions[1].phase is Phase.LANDED and not h.world.commanders[1].armed
    else:
        # it flies the mission on, non-cooperative, and ends it as the others do
        assert not any("land" in t for t in texts)
        assert h.sessions[1].phase is h.sessions[0].phase, [s.phase for s in h.sessions]
