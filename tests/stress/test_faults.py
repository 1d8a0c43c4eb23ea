"""Fault timelines in the lockstep harness (the faults issue's scenarios 1 and 2, short forms)."""

import pytest

from flight.vehicle import Phase
from sim.commander import NavState
from stress.harness import LockstepSwarm
from stress.scenario import load_scenario

SHORT = ["agents=4", "seeds=1", "tasks=[\"circle\"]", "time_limit_s=20", "compute=zero"]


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
