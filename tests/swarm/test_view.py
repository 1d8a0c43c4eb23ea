"""``swarmd launch --foxglove``: a real WebSocket client speaking Foxglove's protocol against a running launch, the
run's MCAP read back with the ``mcap`` reader, and the shipped layout (the view's cores: tests/agent/test_view.py)."""

import json
import os
import re
import socket
import subprocess
import sys
import time

from tests.foxglove_client import watch


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
        def done(seen: dict) -> bool:  # every vehicle flying with its predicted path, and a /metrics message
            ents = seen["entities"]
            return len([k for k in ents if k.startswith("vehicle")]) == 4 and \
                len([k for k in ents if k.startswith("path")]) == 4 and bool(seen["metrics"])

        seen = watch(port, done, 120.0)
        seen["path_points"] = [len(e.lines[0].points) for k, e in seen["entities"].items() if k.startswith("path")]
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

    from agent.view import METRICS_SCHEMA
    from swarm.layout import layout_json

    shipped = (Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "swarmd.json").read_text()
    assert shipped == layout_json()  # rewrite it with: python -m swarm.layout > deploy/foxglove/swarmd.json
    text = json.dumps(json.loads(shipped))
    fields = re.findall(r'"/metrics\.(\w+)"', text)  # every plotted field is one the view publishes
    assert len(fields) == 6 and set(fields) <= set(METRICS_SCHEMA["properties"])
    assert '"/events"' in text and '"world"' in text
