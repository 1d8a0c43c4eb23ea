"""Every drone its own host (docs/deploy.md): daemons on real network stacks, not one shared loopback.

``swarmd launch --netns`` puts each daemon in its own Linux network namespace on a bridge (MAVLink and Zenoh
cross it; one simulator in the root namespace checks ground truth at every physics step); a host whose peer
never answers lands and exits non-zero naming the missing vehicles; two launch hosts in two namespaces joined
by a veth pair fly one mission. These need root (CI runs as root)."""

import json
import os
import subprocess
import sys

import pytest

from swarm import netns

ENV = dict(os.environ, PYTHONUNBUFFERED="1")
QUIET = open(os.devnull, "w")


def _base(k: int) -> int:
    return 30000 + (os.getpid() % 37) * 800 + k * 200


def _left_behind() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [ln.split()[0] for ln in out.splitlines() if ln.startswith(f"{netns.PREFIX}-{os.getpid()}-")]


@pytest.mark.slow
def test_four_daemons_each_in_its_own_namespace_fly_a_mission_to_completion(tmp_path):
    from swarm.launch import LaunchConfig, run_launch

    s = run_launch(LaunchConfig(agents=4, task="circle", time_limit_s=40, base_port=_base(0), netns=True), tmp_path,
                   progress=QUIET)
    assert s["violation_steps"] == 0 and s["min_separation_m"] >= 0.5, s  # ground truth, every physics step
    assert s["all_covered"] and s["clean_shutdown"], s["end_reason"]
    assert set(s["agent_phases_at_end"].values()) == {"landed"}
    addrs = s["netns"]["vehicles"]
    assert len(set(addrs.values())) == 4 and all(a.startswith("10.231.") for a in addrs.values())
    assert s["planner_rounds_median"] > 0 and s["planner_comm_delay_ms_median"] is not None
    log = (tmp_path / "agent1.log").read_text()
    assert addrs["1"] in log  # the daemon listened on its namespace's address
    assert _left_behind() == []


@pytest.mark.full  # a long form (47 s): the harness's link-loss tests run in the default run (docs/faults.md#ci)
@pytest.mark.slow
def test_a_daemon_whose_link_goes_down_for_5_s_is_kept_as_an_obstacle_and_comes_back_observe_only(tmp_path):
    """A real partition: vehicle 2's veth goes down 3 s into the mission for 5 s. Its MAVLink and Zenoh are both
    cut: PX4 (the simulator) holds it on offboard loss, the others keep its last beacon as a lost obstacle
    (docs/design.md §9), and when the link is back its daemon does not take the vehicle back from PX4."""
    from swarm.launch import LaunchConfig, run_launch

    s = run_launch(LaunchConfig(agents=4, task="circle", time_limit_s=30, base_port=_base(1), netns=True,
                                partition=(2.0, 3.0, 5.0)), tmp_path, progress=QUIET)
    assert s["violation_steps"] == 0 and s["min_separation_m"] >= 0.5, s
    cut = s["partition"]
    assert cut["vehicle"] == 2 and cut["up_at"] - cut["down_at"] == pytest.approx(5.0, abs=0.3)
    others = [json.loads((tmp_path / f"agent{v}.json").read_text()) for v in (1, 3, 4)]
    for r in others:
        assert any(e["kind"] == "neighbour" and "vehicle 2 left" in e["text"] for e in r["events"]), r["events"][-5:]
    r2 = json.loads((tmp_path / "agent2.json").read_text())
    assert r2["phase"] in ("external", "observe_only"), r2["phase"]  # PX4 keeps it: never retaken
    assert _left_behind() == []


@pytest.mark.slow
def test_a_host_whose_peer_is_unreachable_lands_and_exits_non_zero_naming_the_missing_vehicles(tmp_path):
    closed = _base(2) + 199  # nothing listens there
    p = subprocess.run([sys.executable, "-m", "agent.cli", "launch", "--agents", "4", "--task", "circle",
                        "--host-vehicles", "1-2", "--base-port", str(_base(2)), "--join-timeout", "8",
                        "--peer", f"tcp/127.0.0.1:{closed}", "--out", str(tmp_path)],
                       capture_output=True, text=True, env=ENV, timeout=240)
    assert p.returncode == 1, p.stdout[-2000:]
    assert f"peer tcp/127.0.0.1:{closed}: unreachable (Connection refused)" in p.stdout
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["missing_vehicles"] == [3, 4]
    assert s["end_reason"].startswith("join timeout: vehicles 3,4 never reported 8 s after take-off")
    assert f"peer tcp/127.0.0.1:{closed} unreachable" in s["end_reason"]
    assert set(s["agent_phases_at_end"].values()) == {"landed"} and s["violation_steps"] == 0
    r1 = json.loads((tmp_path / "agent1.json").read_text())
    assert r1["missing_vehicles"] == [3, 4]  # the daemons say so too
    assert s["wall_s"] < 120
