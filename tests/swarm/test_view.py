"""The live Foxglove view and the run's MCAP (swarm/view.py): what the scene holds, a real WebSocket client speaking
``foxglove.websocket.v1`` against a running launch, and the MCAP read back with the ``mcap`` reader."""

import asyncio
import base64
import json
import os
import re
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from swarm.view import SwarmView, ViewState, metrics, parse_bind, scene_update
from transport.wire import Debug


def _decoder(name: str, fds: bytes):
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(fds).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name)).FromString


def _decode(msg) -> object:
    sc = msg.get_schema()
    return _decoder(sc.name, sc.data)(msg.encode())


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
    assert len(_decoder(s.name, s.data)(m.data).entities) == 7


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _watch(port: int, deadline_s: float) -> dict:
    """A Foxglove WebSocket client: subscribe /scene and /metrics, decode until a scene shows every vehicle with a
    predicted path, then return what it saw."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None) as ws:
        # foxglove-sdk 0.30 names the Foxglove WebSocket protocol foxglove.sdk.v1 (foxglove.websocket.v1 before)
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channels, subs, seen = {}, {}, {"info": info, "scenes": 0, "metrics": []}
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "advertise":
                    new = []
                    for ch in m["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in ("/scene", "/metrics"):
                            sid = len(subs) + 1
                            subs[sid] = ch
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            assert msg[0] == 0x01  # message data: subscription id, log time, payload
            sid, _ = struct.unpack_from("<IQ", msg, 1)
            ch, payload = subs[sid], msg[13:]
            if ch["topic"] == "/metrics":
                seen["metrics"].append(json.loads(payload))
                continue
            scene = _decoder(ch["schemaName"], base64.b64decode(ch["schema"]))(payload)
            seen["scenes"] += 1
            ents = {e.id: e for e in scene.entities}
            paths = [e for k, e in ents.items() if k.startswith("path")]
            if len([k for k in ents if k.startswith("vehicle")]) == 4 and len(paths) == 4 and seen["metrics"]:
                seen.update(topics={c["topic"] for c in channels.values()}, entities=ents,
                            path_points=[len(p.lines[0].points) for p in paths])
                return seen
    raise AssertionError(f"no scene with four flying vehicles and their paths in {deadline_s} s: {seen['scenes']} "
                         "scenes")


def test_a_live_launch_serves_the_scene_to_a_foxglove_websocket_client_and_records_the_same_mcap(tmp_path):
    from mcap.reader import make_reader

    port = _free_port()
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "agent.cli", "launch", "--agents", "4", "--task", "circle",
                          "--time-limit", "20", "--base-port", str(20000 + (os.getpid() % 200) * 100),
                          "--foxglove", f"127.0.0.1:{port}", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:  # the server is up once the launch says so
            log = out / "sim.log"
            if log.exists():
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                    break
                except OSError:
                    pass
            time.sleep(0.3)
        seen = asyncio.run(_watch(port, 120.0))
    finally:
        text, _ = p.communicate(timeout=180)
    assert p.returncode == 0, text[-2000:]
    assert "live view: Foxglove, open connection ws://127.0.0.1" in text
    # read-only: the server offers clients nothing to publish, call or set
    assert not set(seen["info"].get("capabilities", [])) & {"clientPublish", "services", "parameters",
                                                              "parametersSubscribe"}
    assert {"/scene", "/metrics", "/tf", "/vehicle4/pose", "/events"} <= seen["topics"]
    assert {"goals", "graph"} <= set(seen["entities"]) and len(seen["entities"]["goals"].spheres) == 4
    # the NMPC's predicted positions over its horizon: the default 10 nodes and the start
    assert seen["path_points"] == [11] * 4
    assert seen["metrics"][-1]["goals"] == 4
    with open(out / "run.mcap", "rb") as f:
        summ = make_reader(f).get_summary()
    topics = {c.topic: summ.schemas[c.schema_id].name for c in summ.channels.values()}
    assert topics["/scene"] == "foxglove.SceneUpdate" and topics["/vehicle4/pose"] == "foxglove.PoseInFrame"
    assert topics["/agent1/events"] == "foxglove.Log" and "/metrics" in topics
    counts = summ.statistics.channel_message_counts
    scene_id = next(i for i, c in summ.channels.items() if c.topic == "/scene")
    assert counts[scene_id] > 50  # recorded the whole run at 5 Hz, not rebuilt at the end


def test_the_shipped_foxglove_layout_is_the_generated_one_and_shows_the_views_topics():
    from pathlib import Path

    from swarm.layout import layout_json
    from swarm.view import METRICS_SCHEMA

    shipped = (Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "swarmd.json").read_text()
    assert shipped == layout_json()  # rewrite it with: python -m swarm.layout > deploy/foxglove/swarmd.json
    text = json.dumps(json.loads(shipped))
    fields = re.findall(r'"/metrics\.(\w+)"', text)  # every plotted field is one the view publishes
    assert len(fields) == 6 and set(fields) <= set(METRICS_SCHEMA["properties"])
    assert '"/events"' in text and '"world"' in text
