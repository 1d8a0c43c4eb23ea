"""The launcher's mission monitor (swarm/monitor.py), driven directly with positions, statuses and time."""

import numpy as np
import pytest

from agent.mission import plan_from_task
from swarm.monitor import MissionMonitor, MonitorConfig


def at_altitude(ne, alt=2.0):
    return np.column_stack([ne, np.full(len(ne), -alt)])


def monitor(task="circle", n=3, **kw):
    plan = plan_from_task(task, n, time_limit_s=30.0, **({"stages": [{"task": "circle"}, {"task": "zone"}]}
                                                          if task == "sequence" else {}))
    spawn = np.column_stack([np.arange(n) * 3.0, np.zeros(n), np.zeros(n)])
    return plan, MissionMonitor(plan, n, list(range(n)), spawn, 100.0, **kw)


def test_active_at_altitude_then_covered_then_ends_and_lands_until_everyone_is_down():
    plan, m = monitor()
    goals = plan.stages[0].goals_ne_m
    assert m.step(101.0, 0) == m.step(101.0, 0)  # nothing yet: on the ground
    assert m.active_at is None
    m.on_truth(list(enumerate(at_altitude(goals + 3.0))))  # at altitude, away from the goals
    assert not m.step(102.0, 0).ended and m.active_at == pytest.approx(2.0)
    m.on_truth(list(enumerate(at_altitude(goals + 0.05, alt=2.25))))  # on the goals, 0.25 m too high: in 3-D, not
    assert not m.step(103.0, 0).ended and m.covered_at is None and not m.covered_now().any()
    m.on_truth(list(enumerate(at_altitude(goals + 0.05))))
    assert not m.step(104.0, 0).ended and m.covered_at == pytest.approx(4.0) and m.covered_now().all()
    s = m.step(106.5, 0)
    assert s.ended == "covered" and s.send_land and not s.stop
    assert not m.step(107.0, 0).send_land and m.step(108.6, 0).send_land  # repeated every 2 s
    for j in range(1, 4):
        m.on_status(j, {"phase": "landed"})
    assert m.step(109.0, 0).stop
    cov = m.coverage()
    assert cov["end_reason"] == "covered" and cov["truth_goal_distance_max_m"] < 0.1


def test_a_sequence_covers_its_stages_in_order():
    plan, m = monitor("sequence")
    m.on_truth(list(enumerate(at_altitude(plan.stages[1].goals_ne_m + 0.01))))  # the second stage first
    m.step(101.0, 0)
    assert m.stage == 0 and m.covered_at is None
    m.on_truth(list(enumerate(at_altitude(plan.stages[0].goals_ne_m))))
    m.step(102.0, 0)
    assert m.stage == 1 and m.covered_at is None
    m.on_truth(list(enumerate(at_altitude(plan.stages[1].goals_ne_m))))
    m.step(103.0, 0)
    assert m.covered_at == pytest.approx(3.0)


def test_on_the_estimate_coverage_is_judged_on_beacons_and_the_truth_reported_beside():
    plan, m = monitor(judge_on_estimate=True)
    goals = at_altitude(plan.stages[0].goals_ne_m)
    m.on_truth(list(enumerate(goals + np.array([0.3, 0.0, 0.0]))))  # truth 0.3 m off every goal
    m.step(101.0, 0)
    assert m.covered_at is None  # the estimates still sit at the spawn points
    for j in range(3):
        m.on_estimate(j + 1, goals[j])
    m.on_estimate(99, goals[0])  # not a vehicle of this swarm: ignored
    m.step(102.0, 0)
    assert m.covered_at == pytest.approx(2.0) and m.truth_goal_distance_max_m == pytest.approx(0.3)


def test_on_the_estimate_the_altitude_is_the_one_each_vehicle_reports_above_its_own_ground():
    """A vehicle flies its altitude above its estimated take-off ground, so its estimate's z carries that
    estimate's take-off bias. On z alone the goals are never covered; with the altitude its status reports
    they are. Before a vehicle is airborne, its status's altitude is not used."""
    plan, m = monitor(judge_on_estimate=True)
    goals = at_altitude(plan.stages[0].goals_ne_m)
    m.on_truth(list(enumerate(goals)))
    for j in range(3):
        m.on_estimate(j + 1, goals[j] + np.array([0.05, 0.0, 0.4]))  # 0.4 m of take-off bias in the estimate
        m.on_status(j + 1, {"phase": "ready", "alt_m": 2.0})
    m.step(101.0, 0)
    assert m.covered_at is None
    for j in range(3):
        m.on_status(j + 1, {"phase": "flying", "alt_m": 2.0})
    m.step(102.0, 0)
    assert m.covered_at == pytest.approx(2.0)


@pytest.mark.parametrize("case, expect", [
    ("time", "time limit"),
    ("refuse", "every agent refuses takeoff (clock offset 50 ms exceeds 20 ms)"),
    ("outcome", "agents report the mission timeout"),
    ("exited", "all agents exited"),
    ("deadline", "launcher deadline (agents never all reached altitude)"),
])
def test_every_end_reason(case, expect):
    plan, m = monitor()
    if case == "time":
        m.on_truth(list(enumerate(at_altitude(plan.stages[0].goals_ne_m + 3.0))))
        m.step(101.0, 0)
        assert m.step(101.0 + 34.0, 0).ended is None
        assert m.step(101.0 + 35.5, 0).ended == expect
    elif case == "refuse":
        for j in range(1, 4):
            m.on_status(j, {"phase": "ready", "refusal": "clock offset 50 ms exceeds 20 ms"})
        assert m.step(101.0, 0).ended is None and m.step(105.0, 0).ended is None
        assert m.step(106.5, 0).ended == expect
    elif case == "outcome":
        for j in range(1, 4):
            m.on_status(j, {"phase": "flying", "outcome": "timeout"})
        assert m.step(101.0, 0).ended == expect
    elif case == "exited":
        assert m.step(101.0, 2).ended is None and m.step(101.0, 3).ended == expect
        assert m.step(101.1, 3).stop  # nobody left to land
    else:
        assert m.step(100.0 + 119.0, 0).ended is None and m.step(100.0 + 120.5, 0).ended == expect


def test_landing_gives_up_after_its_timeout():
    plan, m = monitor()
    assert m.step(101.0, 3).ended
    m2 = monitor()[1]
    for j in range(1, 4):
        m2.on_status(j, {"phase": "flying", "outcome": "covered"})
    m2.step(101.0, 0)
    assert not m2.step(140.0, 0).stop and m2.step(141.5, 0).stop


def test_mission_everywhere_needs_every_daemon_on_this_mission():
    plan, m = monitor()
    m.on_status(1, {"mission": plan.mission_id})
    m.on_status(2, {"mission": plan.mission_id})
    assert not m.mission_everywhere
    m.on_status(3, {"mission": "another"})
    assert not m.mission_everywhere
    m.on_status(3, {"mission": plan.mission_id})
    assert m.mission_everywhere


def test_live_min_separation_over_the_truth_fed_in():
    _, m = monitor()
    m.on_truth([(0, np.zeros(3)), (1, np.array([0.8, 0.0, 0.0]))])
    m.on_truth([(7, np.zeros(3))])  # out of range: ignored
    assert m.live_min_m == pytest.approx(0.8)


@pytest.mark.parametrize("bad", [{"covered_hold_s": 0.0}, {"landing_timeout_s": float("nan")}, {"refusal_s": -1}])
def test_monitor_config_refuses_bad_values(bad):
    with pytest.raises(ValueError, match="monitor"):
        MonitorConfig(**bad)


def test_a_vehicle_never_heard_ends_the_run_at_the_join_timeout_naming_it():
    """Two hosts that never join: this host's vehicles 1-2 fly, 3-4 never report. join_timeout_s after the
    first local take-off the run ends (every local vehicle lands), naming the missing ids; a swarm that is
    complete is not ended by it."""
    plan = plan_from_task("circle", 4, time_limit_s=30.0)
    spawn = np.column_stack([np.arange(4) * 3.0, np.zeros(4), np.zeros(4)])
    m = MissionMonitor(plan, 4, [0, 1], spawn, 100.0, cfg=MonitorConfig(join_timeout_s=10.0))
    m.on_status(1, {"phase": "ready"})
    m.on_status(2, {"phase": "ready"})
    assert m.step(150.0, 0).ended is None and m.first_takeoff_s is None  # nobody airborne: no clock yet
    m.on_status(1, {"phase": "takeoff"})
    m.step(151.0, 0)
    assert m.first_takeoff_s == pytest.approx(51.0) and m.missing() == [3, 4]
    assert m.step(161.0, 0).ended is None
    s = m.step(161.5, 0)
    assert s.ended == "join timeout: vehicles 3,4 never reported 10 s after take-off" and s.send_land
    assert m.missing_at_end == [3, 4]
    # a remote host's vehicle airborne does not start this host's clock; a complete swarm is never ended by it
    m2 = MissionMonitor(plan, 4, [0, 1], spawn, 100.0, cfg=MonitorConfig(join_timeout_s=10.0))
    m2.on_status(3, {"phase": "flying"})
    m2.step(101.0, 0)
    assert m2.first_takeoff_s is None
    for j in range(1, 5):
        m2.on_status(j, {"phase": "flying"})
    m2.step(102.0, 0)
    assert m2.step(130.0, 0).ended is None and m2.missing() == []


def test_a_vehicle_px4_landed_counts_as_down_once_disarmed():
    """After a partition PX4 flies the vehicle (its daemon watches, phase external); the launcher's land makes
    the daemon command PX4's Land. Once PX4 reports it disarmed the run stops, without waiting out the timeout."""
    plan, m = monitor()
    assert m.step(101.0, 3).ended  # ended: landing
    m.on_status(1, {"phase": "landed"})
    m.on_status(2, {"phase": "landed"})
    m.on_status(3, {"phase": "external", "armed": True})
    assert not m.step(102.0, 0).stop
    m.on_status(3, {"phase": "external", "armed": False})
    assert m.step(103.0, 0).stop


def test_agents_complete_on_their_estimates_waits_for_the_truth_a_moment():
    """The daemons judge on their estimates, the monitor on ground truth: every agent reporting "complete"
    while the truth still has a goal 0.25 m off does not end the run at once; truth covering within the grace
    ends it covered, and a truth that never agrees ends it after the grace, with the goal named."""
    plan, m = monitor()
    goals = plan.stages[0].goals_ne_m
    m.on_truth(list(enumerate(at_altitude(goals + 3.0))))
    m.step(101.0, 0)
    off = goals.copy()
    off[0, 0] += 0.25
    m.on_truth(list(enumerate(at_altitude(off))))
    for j in range(1, 4):
        m.on_status(j, {"phase": "flying", "outcome": "complete"})
    assert m.step(102.0, 0).ended is None and m.step(106.5, 0).ended is None
    m.on_truth(list(enumerate(at_altitude(goals))))
    assert m.step(106.8, 0).ended == "agents report the mission complete" and m.covered_at is not None
    _, m2 = monitor()
    m2.on_truth(list(enumerate(at_altitude(goals + 3.0))))
    m2.step(101.0, 0)
    m2.on_truth(list(enumerate(at_altitude(off))))
    for j in range(1, 4):
        m2.on_status(j, {"phase": "flying", "outcome": "complete"})
    assert m2.step(102.0, 0).ended is None
    assert m2.step(107.5, 0).ended == "agents report the mission complete"
    assert [u["goal"] for u in m2.uncovered_at_end()] == [0]
