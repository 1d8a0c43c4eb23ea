import json
import re

import numpy as np
import pytest

from agent.mission import (
    MIN_GOAL_SPACING_M,
    SEQUENCE,
    TASKS,
    MissionError,
    MissionPlan,
    MissionProgress,
    check_spacing,
    circle,
    default_circle_radius_m,
    goals_from_file,
    parse_task_params,
    plan_from_task,
    zone,
)
from transport.wire import decode, encode


def _min_dist(g):
    d = np.linalg.norm(g[:, None] - g[None], axis=-1) + np.eye(len(g)) * 1e9
    return d.min()


def test_circle_default_radius_follows_the_spacing_rule():
    assert default_circle_radius_m(10) == 4.0
    r = default_circle_radius_m(60)
    assert r >= 60 * MIN_GOAL_SPACING_M / (2 * np.pi)  # docs/design.md's arc rule, applied to the chord
    g = circle(60, (10, 10))
    assert _min_dist(g) >= MIN_GOAL_SPACING_M - 1e-9
    assert np.allclose(np.linalg.norm(g - 10.0, axis=1), r)


def test_zone_spreads_goals_evenly_inside_the_polygon():
    g = zone(10, [(4, 4), (16, 4), (16, 16), (4, 16)])
    assert g.shape == (10, 2)
    assert np.all((g > 4) & (g < 16))
    assert _min_dist(g) > 2.5  # evenly spread over 144 m^2, not clumped
    tri = zone(6, [(0, 0), (10, 0), (0, 10)])
    assert np.all(tri.sum(axis=1) < 10)  # inside the triangle
    with pytest.raises(MissionError, match="too small"):
        zone(50, [(0, 0), (0.1, 0), (0, 0.1)])


def test_goals_closer_than_deff_plus_2c_are_refused():
    with pytest.raises(MissionError, match="cannot all be covered"):
        check_spacing(np.array([[0.0, 0.0], [0.5, 0.0]]), "file")
    with pytest.raises(MissionError, match="cannot all be covered"):
        plan_from_task("circle", 10, radius_m=1.0)


def test_sequence_travels_the_wire_and_comes_back_identical():
    plan = plan_from_task("sequence", 6, stages=[{"task": "circle"}, {"task": "zone", "time_limit_s": 30}],
                          altitude_m=3.0, time_limit_s=45)
    m = decode(encode(plan.to_wire(7, 100.0)))
    back = MissionPlan.from_wire(m)
    assert [s.task for s in back.stages] == ["circle", "zone"]
    assert [s.time_limit_s for s in back.stages] == [45, 30]
    assert back.altitude_m == 3.0 and back.time_limit_s == 75
    for a, b in zip(plan.stages, back.stages):
        assert np.allclose(a.goals_ne_m, b.goals_ne_m)


def test_goals_from_file_json_and_csv_and_bad_files(tmp_path):
    (tmp_path / "g.json").write_text(json.dumps([[1, 2], [5, 6]]))
    (tmp_path / "g.csv").write_text("# north,east\n1,2\n5,6\n")
    (tmp_path / "bad.csv").write_text("1,2,3\n")
    (tmp_path / "text.csv").write_text("a,b\n")
    assert np.allclose(goals_from_file(tmp_path / "g.json"), goals_from_file(tmp_path / "g.csv"))
    for name, why in (("bad.csv", "pairs"), ("text.csv", "pairs"), ("missing.json", "No such file")):
        with pytest.raises(MissionError, match=why):
            goals_from_file(tmp_path / name)
    with pytest.raises(MissionError, match="task"):
        plan_from_task("spiral", 4)
    with pytest.raises(MissionError, match="altitude"):
        plan_from_task("circle", 4, altitude_m=0.1)


def test_progress_advances_stages_on_coverage_and_times_out_naming_what_was_left():
    plan = plan_from_task("sequence", 2, stages=[{"task": "circle", "goals": 2, "time_limit_s": 10},
                                                 {"task": "circle", "goals": 2, "radius_m": 6.0, "time_limit_s": 5}])
    pr = MissionProgress(plan, started_s=0.0, hold_s=1.0)
    at_alt = np.full((2, 1), plan.altitude_m)
    g0 = np.hstack([plan.stages[0].goals_ne_m + 0.05, at_alt])
    assert pr.update(1.0, g0) is None  # covered, but not yet held for 1 s
    text = pr.update(2.1, g0)
    assert "stage 0" in text and "covered" in text and pr.stage == 1
    away = np.array([[0.0, 0.0, 2.0], [1.0, 1.0, 2.0]])
    assert pr.update(5.0, away) is None
    text = pr.update(7.2, away)
    assert "timed out" in text and pr.outcome == "timeout"
    assert pr.stage_results[1]["uncovered_goals"] == [0, 1]
    assert pr.stage_results[0]["covered"] and pr.stage_results[0]["time_s"] == pytest.approx(1.0)


def test_coverage_is_judged_in_3d_so_a_vehicle_over_its_goal_or_of_unknown_height_covers_nothing():
    """docs/design.md §6: within c in 3-D. The daemons judged in 2-D before, and said a circle was complete
    with vehicles 0.3-1.8 m above their goals (pushed up by the barrier), which the launcher's monitor then
    never saw covered."""
    from agent.mission import covered, goal_distances_m

    goals = np.array([[0.0, 0.0], [3.0, 0.0]])
    on = np.array([[0.05, 0.0, 2.0], [3.0, 0.1, 2.1]])
    assert covered(goals, on, 2.0).all()
    assert goal_distances_m(goals, on, 2.0)[1, 1] == pytest.approx(np.hypot(0.1, 0.1))
    over = on + [0.0, 0.0, 0.25]  # horizontally on the goals, 0.25 m too high
    assert not covered(goals, over, 2.0).any()
    unknown = on.copy()
    unknown[1, 2] = np.nan  # a neighbour that sent no height
    assert covered(goals, unknown, 2.0).tolist() == [True, False]
    assert not covered(goals, np.zeros((0, 3)), 2.0).any()
    for flat in (on[:, :2], np.zeros((3, 2))):  # 2-D robots: refused, never judged horizontally by accident
        with pytest.raises(ValueError, match="north, east, height"):
            covered(goals, flat, 2.0)


def test_a_mission_names_its_vehicles_on_the_wire_and_bad_lists_are_refused():
    from agent.mission import MissionError, MissionPlan, parse_vehicles

    plan = plan_from_task("circle", 4, vehicles=(1, 2, 3, 4))
    back = MissionPlan.from_wire(plan.to_wire(1, 0.0))
    assert back.vehicles == (1, 2, 3, 4)
    assert MissionPlan.from_wire(plan_from_task("circle", 4).to_wire(1, 0.0)).vehicles == ()  # not named: unchecked
    assert parse_vehicles("1-3,7, 5") == (1, 2, 3, 5, 7) and parse_vehicles("") == ()
    for bad in ("a", "3-1", "0", "1-70000", "2-x"):
        with pytest.raises(MissionError, match="vehicles"):
            parse_vehicles(bad)
    m = plan.to_wire(1, 0.0)
    m.params["vehicles"] = "1,two"
    with pytest.raises(MissionError, match="vehicles"):
        MissionPlan.from_wire(m)


def _example_spec(task: str, tmp_path) -> dict:
    """One spec per registered task, every parameter given; a task registered without one fails the test below."""
    if task == "file":
        f = tmp_path / "goals.json"
        f.write_text(json.dumps([[0.0, 0.0], [0.0, 3.0], [3.0, 0.0], [3.0, 3.0]]))
        return {"path": str(f)}
    return {"circle": {"center_ne_m": [0.0, 5.0], "radius_m": 5.0},
            "zone": {"rect_ne_m": [0.0, 0.0, 8.0, 8.0]}}[task]


@pytest.mark.parametrize("task", list(TASKS))
def test_every_registered_task_builds_a_flyable_plan_and_refuses_unknown_parameters(task, tmp_path):
    spec = _example_spec(task, tmp_path)
    assert set(spec) <= set(TASKS[task].params)
    plan = plan_from_task(task, 4, time_limit_s=20.0, **spec)
    (st,) = plan.stages
    assert st.task == task and st.goals_ne_m.shape == (4, 2) and st.time_limit_s == 20.0
    check_spacing(st.goals_ne_m, task)
    back = MissionPlan.from_wire(decode(encode(plan.to_wire(1, 0.0))))  # as every daemon receives it
    assert np.allclose(back.stages[0].goals_ne_m, st.goals_ne_m) and back.stages[0].task == task
    seq = plan_from_task(SEQUENCE, 4, stages=[{"task": task, **spec}, {"task": task, **spec}])
    assert [s.task for s in seq.stages] == [task, task]
    with pytest.raises(MissionError, match=f"{task}.radius: not a parameter of task '{task}'"):
        plan_from_task(task, 4, radius=3.0, **spec)  # a misspelt parameter is an error, not a silent default


def test_task_parameters_from_the_command_line_are_checked_against_the_registry():
    assert parse_task_params(["radius_m=6", "center_ne_m=[1, 2]"], "circle") == {"radius_m": 6,
                                                                                  "center_ne_m": [1, 2]}
    assert parse_task_params(["path=goals.csv"], "file") == {"path": "goals.csv"}
    with pytest.raises(MissionError, match="not a parameter of task 'zone'"):
        parse_task_params(["radius_m=6"], "zone")
    with pytest.raises(MissionError, match="expected KEY=VALUE"):
        parse_task_params(["radius_m"], "circle")


@pytest.mark.parametrize("task,spec,why", [
    ("circle", {"radius_m": "x"}, "circle.radius_m: expected a number > 0, got 'x'"),
    ("circle", {"radius_m": -2}, "circle.radius_m: expected a number > 0, got -2"),
    ("circle", {"radius_m": True}, "circle.radius_m: expected a number > 0, got True"),
    ("circle", {"center_ne_m": [1.0]}, "circle.center_ne_m: expected 2 numbers, got [1.0]"),
    ("circle", {"center_ne_m": "ab"}, "circle.center_ne_m: expected 2 numbers, got 'ab'"),
    ("zone", {"rect_ne_m": [0, 0, 10]}, "zone.rect_ne_m: expected 4 numbers, got [0, 0, 10]"),
    ("zone", {"rect_ne_m": [0, 0, "a", 9]}, "zone.rect_ne_m: expected 4 numbers"),
    ("zone", {"polygon_ne_m": [[0, 0], [9]]}, "zone.polygon_ne_m: expected a list of [north, east] pairs"),
    ("zone", {"polygon_ne_m": [[0, 0], [9, 0], [9, float("inf")]]}, "zone.polygon_ne_m: expected a list"),
])
def test_a_task_parameter_of_the_wrong_shape_is_refused_naming_it(task, spec, why):
    """Parameters come from a command line, a file or the wire: a wrong type is one MissionError naming the key,
    never a TypeError from deep inside the shape's geometry."""
    with pytest.raises(MissionError, match=re.escape(why)):
        plan_from_task(task, 4, **spec)


def test_swarmd_mission_refuses_a_bad_task_parameter_in_one_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "agent.cli", "mission", "--task", "circle", "--agents", "4",
                        "--param", "radius=3"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == ("swarmd mission: --param radius: not a parameter of task 'circle' "
                                "(its parameters: center_ne_m, radius_m)")
