"""The simulator answers commands as real PX4 does: the ACK matrix recorded on PX4 v1.16 SITL
(tools/px4_ack_matrix.py, sim/conformance.py), replayed step by step over real MAVLink bytes."""

import json
from pathlib import Path

import pytest

from sim.conformance import SCRIPT, UdpAutopilot, run_script

FIXTURE = Path(__file__).with_name("fixtures") / "px4-v1.16-ack-matrix.json"


@pytest.fixture(scope="module")
def recorded():
    return json.loads(FIXTURE.read_text())


def test_the_fixture_covers_the_whole_script(recorded):
    assert recorded["script"] == [s.name for s in SCRIPT] and set(recorded["acks"]) == set(recorded["script"])
    assert all(v["acks"] for v in recorded["acks"].values())  # PX4 answered every command


def test_every_command_gets_px4s_acks_and_leaves_px4s_state(sim_factory, recorded):
    sim = sim_factory(vehicles=1)
    cfg = sim.server.cfg
    ap = UdpAutopilot(cfg.host, cfg.send_base_port, cfg.bind_base_port)
    try:
        assert ap.wait_heartbeat(5.0)
        ours = run_script(ap, window_s=0.3)  # the simulator answers at once; PX4 was given ACK_WINDOW_S
    finally:
        ap.close()
    diff = []
    for name, want in recorded["acks"].items():
        got = ours.get(name, {})
        if got != want:
            diff.append(f"{name}: PX4 {want['acks']} -> {want['state_after']}; "
                        f"sim {got.get('acks')} -> {got.get('state_after')}")
    assert not diff, "\n".join(diff)
    assert sim.world.bad_input_counts().get("handler_error", 0) == 0
