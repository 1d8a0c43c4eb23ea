"""The daemon's join timeout (agent/daemon.py, docs/deploy.md#joining-before-flying), on the daemon's own cores in the
lockstep harness: a mission that names a vehicle no daemon ever hears lands every vehicle that is up."""

import dataclasses

from stress.harness import LockstepSwarm
from stress.scenario import load_scenario
from swarm.monitor import MonitorStep


def test_a_mission_vehicle_never_heard_lands_every_daemon_after_the_join_timeout():
    sc = load_scenario("smoke")  # three drones
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    # the mission names a fourth vehicle that never comes up (its host never joined)
    h._mission = dataclasses.replace(h.plan, vehicles=(1, 2, 3, 4)).to_wire(1, 0.0)
    h.monitor.step = lambda now_s, agents_exited: MonitorStep()  # no launcher landing: the daemons decide
    timeout_s = h.agents[0].cfg.safety.join_timeout_s
    takeoff = None
    while h.now_s < 90.0 and h.step():
        if takeoff is None and all(a.report.takeoff_s is not None for a in h.agents):
            takeoff = h.now_s
        if takeoff is not None and h.now_s < takeoff + timeout_s - 1.0:
            assert not any(a.join_failed for a in h.agents)  # not before its time
        if all(s.phase.value == "landed" for s in h.sessions):
            break
    assert takeoff is not None
    # on the ground, each waited join_wait_s for the missing one first (its clock could not be checked)
    wait_s = h.agents[0].cfg.safety.join_wait_s
    assert min(a.report.takeoff_s for a in h.agents) >= wait_s
    for a in h.agents:
        assert a.join_failed == [4] and a.missing_vehicles() == [4]
        assert any(e["kind"] == "join" and "vehicles 4 of mission" in e["text"] for e in a.report.events), \
            a.report.events[-3:]
    assert all(s.phase.value == "landed" for s in h.sessions)
    assert h.world.separation.violation_steps == 0


def test_a_mission_whose_vehicles_are_all_heard_takes_off_without_the_join_wait():
    sc = load_scenario("smoke")
    h = LockstepSwarm(sc, "circle", 0.0, sc.seed_list[0])
    h._mission = dataclasses.replace(h.plan, vehicles=(1, 2, 3)).to_wire(1, 0.0)
    wait_s = h.agents[0].cfg.safety.join_wait_s
    while h.now_s < wait_s and h.step():
        pass
    assert all(a.report.takeoff_s is not None and a.report.takeoff_s < wait_s for a in h.agents)
    # every neighbour's clock was sampled before the take-off
    assert all(set(a.offsets.offsets(h.now_s)) == {1, 2, 3} - {a.cfg.id} for a in h.agents)
