"""The view's cores (agent/view.py): what the scene and the metrics hold, bind addresses, and the MCAP it records
read back with the ``mcap`` reader."""

import numpy as np
import pytest

from agent.view import SwarmView, ViewState, metrics, parse_bind, protobuf_decoder, scene_update
from transport.wire import Debug


def _decode(msg) -> object:
    sc = msg.get_schema()
    return protobuf_decoder(sc.name, sc.data)(msg.encode())


def _state(**kw) -> ViewState:
    base = dict(pos_ned_m=np.array([[1.0, 1.0, -2.0], [3.0, 3.0, -2.0], [6.0, 1.0, -2.0]]),
                phases={1: "flying", 2: "external", 3: "flying"}, goals_ne_m=np.array([[1.0, 1.0], [5.0, 5.0]]),
                covered=np.array([True, False]), altitude_m=2.0, d_safe_m=0.5, d_eff_m=0.94,
                debug={1: Debug(1, 1, 1.0, (2.0, 2.5), np.array([[1.0, 1.0, -2.0], [1.2, 1.3, -2.0],
                                                                   [1.4, 1.6, -2.0]]), (2, 3), 0.8)},
                planner={1: {"comm_ms_p50": 4.0, "round_ms_p50": 9.0}, 2: {"comm_ms_p50": -1.0}})
    return ViewState(**{**base, **kw})


def test_the_scene_holds_vehicles_radii_goals_subgoals_paths_and_the_graph():
    m = _decode(scene_update(_state()))
    ents = {e.id: e for e in m.entities}
    assert set(ents) == {"vehicle1", "vehicle2", "vehicle3", "goals", "subgoal1", "path1", "graph"}
    v1, v2 = ents["vehicle1"], ents["vehicle2"]
    assert [s.size.x for s in v1.spheres] == pytest.approx([0.5, 0.94])  # d_safe/2 and d_eff/2 as radii
    assert v1.spheres[0].color.b > v1.spheres[0].color.r and v2.spheres[0].color.r > v2.spheres[0].color.b
    assert v1.texts[0].text == "1 flying" and all(e.frame_id == "swarm_ned" for e in m.entities)
    goals = ents["goals"].spheres
    assert [(g.pose.position.x, g.pose.position.z) for g in goals] == [(1.0, -2.0), (5.0, -2.0)]
    assert goals[0].color.g > goals[0].color.r and goals[1].color.r > goals[1].color.g  # covered green, red not
    assert (ents["subgoal1"].cubes[0].pose.position.x, ents["subgoal1"].cubes[0].pose.position.y) == (2.0, 2.5)
    assert len(ents["path1"].lines[0].points) == 3
    graph = ents["graph"].lines[0].points  # vehicle 1 to 2 and to 3: two segments
    assert [(p.x, p.y) for p in graph] == [(1.0, 1.0), (3.0, 3.0), (1.0, 1.0), (6.0, 1.0)]


def test_metrics_are_medians_over_what_was_measured():
    m = metrics(_state(separation_min_m=1.5), 12.0)
    assert m["goals_covered"] == 1 and m["goals"] == 2 and m["separation_min_m"] == 1.5
    assert m["separation_now_m"] == pytest.approx(np.hypot(2.0, 2.0), abs=1e-3)
    assert m["comm_delay_ms_p50"] == 4.0  # -1 (nothing measured yet) is left out
    assert m["nmpc_ms_p50"] == 0.8 and m["vehicles_flying"] == 2
    assert metrics(_state(debug={}, planner={}), 0.0)["nmpc_ms_p50"] is None


@pytest.mark.parametrize("text, says", [("localhost:8765", "expected HOST:PORT with an IP address"),
                                        ("127.0.0.1:x", "the port must be a number"),
                                        ("127.0.0.1:70000", "the port must be in")])
def test_a_bad_bind_address_is_one_line(text, says):
    with pytest.raises(ValueError, match=says):
        parse_bind(text)
    assert parse_bind(":9000") == ("127.0.0.1", 9000) and parse_bind("0.0.0.0") == ("0.0.0.0", 8765)


def test_the_mcap_is_recorded_as_the_view_goes_with_foxgloves_schemas(tmp_path):
    from mcap.reader import make_reader

    v = SwarmView(3, tmp_path / "r.mcap")
    for k in range(30):
        v.update(0.05 * k, _state())
    v.event("a launcher event")
    v.event("an agent's", channel="/agent2/events", name="agent2")
    v.close()
    with open(tmp_path / "r.mcap", "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        schemas = {c.topic: (summ.schemas[c.schema_id].name, c.message_encoding) for c in summ.channels.values()}
        scenes = [(s, m) for s, ch, m in r.iter_messages(topics=["/scene"])]
    assert schemas["/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert schemas["/vehicle3/pose"] == ("foxglove.PoseInFrame", "protobuf")
    assert schemas["/tf"] == ("foxglove.FrameTransform", "protobuf")
    assert schemas["/events"] == schemas["/agent2/events"] == ("foxglove.Log", "protobuf")
    assert schemas["/metrics"] == ("swarmd.Metrics", "json")
    assert len(scenes) == 8  # 1.45 s at 5 Hz
    s, m = scenes[-1]
    assert len(protobuf_decoder(s.name, s.data)(m.data).entities) == 7


def test_a_daemons_own_view_shows_itself_its_neighbours_and_its_plan():
    """``swarmd agent --foxglove``: the daemon core's view (Agent.view_state), here on three daemons of the lockstep
    harness (the same cores as the live daemon) in flight."""
    from stress.harness import LockstepSwarm
    from stress.scenario import load_scenario

    h = LockstepSwarm(load_scenario("smoke", []), "circle", 0.0, 2000)
    while h.now_s < 25.0 and not all(s.phase.value == "flying" for s in h.sessions):
        h.step()
    for _ in range(40):  # two seconds of the mission: a plan, a subgoal, a round
        h.step()
    a = h.agents[1]
    s = a.view_state(h.now_s)
    assert s.pos_ned_m.shape == (3, 3) and np.all(np.isfinite(s.pos_ned_m))  # itself and the two it hears
    assert s.phases[2] == "flying" and s.phases[1] == s.phases[3] == "mission"  # its phase, their beacons' modes
    assert len(s.goals_ne_m) == 3 and s.d_eff_m > s.d_safe_m == 0.5
    d = s.debug[2]
    assert d.subgoal_ne_m is not None and len(d.path_ned_m) == 11 and set(d.neighbours) <= {1, 3}
    ents = {e.id for e in _decode(scene_update(s)).entities}
    assert {"vehicle1", "vehicle2", "vehicle3", "goals", "subgoal2", "path2"} <= ents
    # a vehicle it has not heard is not drawn, and does not count for the separation
    s.pos_ned_m = np.vstack([s.pos_ned_m, np.full((1, 3), np.nan)])
    ents = {e.id for e in _decode(scene_update(s)).entities}
    assert "vehicle4" not in ents and np.isfinite(metrics(s, 0.0)["separation_now_m"])

