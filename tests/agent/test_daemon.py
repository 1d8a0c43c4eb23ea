"""The daemon as a user runs it: real processes, real Zenoh on 127.0.0.1, the simulator over MAVLink/UDP."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from agent.daemon import main as agent_main
from agent.mission import plan_from_task
from flight.neighbours import NeighbourMode
from transport import keys
from transport.backend import SessionConfig, open_backend
from transport.wire import Beacon, Status, WireError, decode, encode

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


@pytest.mark.parametrize("text, message", [
    ("colour = 1", "agent.colour: unknown key"),
    ("id = 0", "agent: id must be in [1, 250]"),
    ("[control]\nrate_hz = 1000", "agent.control: rate_hz must be in [20, 250]"),
    ('[link]\nconnect = "tcp://x:1"', "agent.link: connect:"),
    ("id = ", "not valid TOML"),
    ('[planner]\nkind = "magic"', "agent.planner.kind: must be one of"),
    ('[planner]\nwake = "soon"', "agent.planner.wake: must be one of"),
    ('[transport]\nlisten = "tcp/127.0.0.1:7447"', "agent.transport.listen: expected an array"),
    ('swarm = "a b"', "swarm name"),
    ("[transport]\nbeacon_hz = 10", "needs listen or connect endpoints"),
    ('area_ne_m = [0, 0, -1, 5]', "area_ne_m must be"),
    ("[safety]\nbattery_land_pct = 120", "battery_land_pct must be in [0, 100)"),
    ('[safety]\nestimator = "px4-sih"\nestimate_error_m = 0.2', "below the 'px4-sih' estimator's measured p99"),
    ('[link]\nset_px4_params = "COM_OBL_RC_ACT"', "is not NAME=VALUE"),
])
def test_a_bad_config_file_gives_one_clear_error_line(tmp_path, capsys, text, message):
    f = tmp_path / "drone.toml"
    f.write_text(text + "\n")
    assert agent_main(["--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert err[0].startswith("swarmd agent: config error:")


def test_missing_file_and_missing_bundle_are_one_line_errors_without_a_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "agent.daemon", "--config", str(tmp_path / "nope.toml")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "no such config file" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "agent.daemon", "--listen", "tcp/127.0.0.1:0", "--planner", "gatp",
                        "--bundle", str(tmp_path / "no-bundle")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "no-bundle" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


class _Rig:
    """One simulated vehicle (its own process), a test-side Zenoh session and daemons started on demand."""

    def __init__(self, tmp_path, base: int) -> None:
        self.tmp, self.base, self.zp = tmp_path, base, base + 150
        cfg = tmp_path / "sim.toml"
        cfg.write_text(f"[sim]\nvehicles = 1\nbind_base_port = {base}\nsend_base_port = {base + 50}\n"
                       "spawn_ne_m = [[5.0, 5.0]]\n[sim.feed]\nenabled = false\n")
        self.sim = subprocess.Popen([sys.executable, "-m", "sim.cli", "run", "--config", str(cfg), "--out",
                                     str(tmp_path / "sim"), "--quiet"], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.STDOUT, env=ENV, start_new_session=True)
        self.bus = open_backend(SessionConfig(listen=(f"tcp/127.0.0.1:{self.zp}",), lease_ms=1000))
        self.status = self.bus.subscribe(keys.all_of("t", "status"), capacity=1024)
        self.beacons = self.bus.subscribe(keys.all_of("t", "beacon"), capacity=4096)
        self.procs: list[subprocess.Popen] = []
        self.last: dict = {}

    def daemon(self, k: int, env=None, extra=()) -> subprocess.Popen:
        args = [sys.executable, "-m", "agent.daemon", "--id", "1", "--swarm", "t", "--planner", "hungarian",
                "--connect", f"udpin://127.0.0.1:{self.base + 50}", "--origin", "5,5,0",
                "--listen", f"tcp/127.0.0.1:{self.zp + 1 + k}", "--peer", f"tcp/127.0.0.1:{self.zp}",
                "--rate-hz", "25", "--nodes", "10", "--summary", str(self.tmp / f"agent{k}.json"),
                "--set-px4-params", "swarm", *extra]
        log = open(self.tmp / f"agent{k}.log", "w")
        p = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env or ENV, start_new_session=True)
        self.procs.append(p)
        return p

    def mission(self, goal_ne=(7.0, 5.0)) -> None:
        g = self.tmp / "goal.json"
        g.write_text(json.dumps([list(goal_ne)]))
        plan = plan_from_task("file", 1, path=str(g), altitude_m=2.0, time_limit_s=60)
        self.bus.publish(keys.key("t", "mission", 0), encode(plan.to_wire(1, time.time())))

    def poll_status(self) -> dict:
        for _key, payload in self.status.drain():
            try:
                st = decode(payload, expected=Status)
            except WireError:  # the fuzz test's own garbage
                continue
            self.last = {"state": st.state, **st.info}
        return self.last

    def wait_phase(self, phases, timeout_s: float, publish_mission: bool = False) -> dict:
        end = time.monotonic() + timeout_s
        next_pub = 0.0
        while time.monotonic() < end:
            if publish_mission and time.monotonic() >= next_pub:
                next_pub = time.monotonic() + 1.0
                self.mission()
            st = self.poll_status()
            if st.get("phase") in phases:
                return st
            time.sleep(0.05)
        raise AssertionError(f"phase never in {phases}: last status {st}")

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.status.close()
        self.beacons.close()
        self.bus.close()
        if self.sim.poll() is None:
            self.sim.send_signal(signal.SIGTERM)
            self.sim.wait(20)


@pytest.fixture
def rig(tmp_path):
    r = _Rig(tmp_path, 30000 + (os.getpid() % 200) * 100 % 20000)
    yield r
    r.close()


def test_notify_ready_and_watchdog_then_sigterm_lands_while_beaconing(rig, tmp_path):
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(0.2)
    env = dict(ENV, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
    p = rig.daemon(0, env=env)
    got: list[str] = []
    end = time.monotonic() + 40
    while time.monotonic() < end and not ("READY=1" in got and "WATCHDOG=1" in got):
        try:
            got += sock.recv(4096).decode().splitlines()
        except TimeoutError:
            pass
    assert "READY=1" in got and "WATCHDOG=1" in got, got
    assert got.index("READY=1") < got.index("WATCHDOG=1")  # the watchdog is pinged only once READY
    # the NMPC build extends systemd's start timeout before anything else, and hands it back after
    extend = [k for k, m in enumerate(got) if m.startswith("EXTEND_TIMEOUT_USEC=")]
    assert len(extend) == 2 and extend[0] == 0 and extend[1] < got.index("READY=1"), got
    rig.wait_phase({"flying"}, 60, publish_mission=True)
    time.sleep(2.0)
    rig.beacons.drain()
    p.send_signal(signal.SIGTERM)
    modes, alts = [], []
    end = time.monotonic() + 60
    while time.monotonic() < end and p.poll() is None:
        for _key, payload in rig.beacons.drain():
            b = decode(payload, expected=Beacon)
            modes.append(b.mode)
            alts.append(-b.pos_ned_m[2])
        time.sleep(0.05)
    assert p.wait(10) == 0
    report = json.loads((tmp_path / "agent0.json").read_text())
    assert report["phase"] == "landed"
    assert any("stop requested" in e["text"] for e in report["events"])
    # it kept beaconing all the way down, flagged as landing
    assert modes.count(int(NeighbourMode.LANDING)) >= 20, modes[:10]
    assert max(alts) > 1.5 and min(alts) < 0.2
    sock.close()


def test_a_daemon_started_beside_a_flying_vehicle_stays_observe_only(rig, tmp_path):
    first = rig.daemon(0)
    rig.wait_phase({"flying"}, 60, publish_mission=True)
    time.sleep(1.0)
    os.killpg(first.pid, signal.SIGKILL)  # a crash: PX4 loses offboard and holds
    first.wait()
    time.sleep(0.5)
    rig.status.drain()  # the dead daemon's last words
    rig.last = {}
    second = rig.daemon(1)
    st = rig.wait_phase({"observe_only", "ready", "flying", "takeoff"}, 40, publish_mission=True)
    assert st["phase"] == "observe_only", st
    t_end = time.monotonic() + 6.0
    seen = set()
    while time.monotonic() < t_end:  # the mission is there; it still must not take control
        rig.mission()
        seen.add(rig.poll_status().get("phase"))
        time.sleep(0.3)
    assert seen == {"observe_only"}, seen
    rig.beacons.drain()
    time.sleep(0.5)
    modes = {decode(pl, expected=Beacon).mode for _k, pl in rig.beacons.drain()}
    assert modes == {int(NeighbourMode.OBSERVE_ONLY)}, modes
    # SIGTERM with the vehicle armed in PX4's Hold: PX4's Land is commanded and the daemon exits only
    # once the vehicle is disarmed (flight/lifecycle.py), never leaving it armed
    second.send_signal(signal.SIGTERM)
    assert second.wait(30) == 0
    summary = json.loads((tmp_path / "agent1.json").read_text())
    assert summary["armed_at_exit"] is False and "disarmed" in summary["exit_reason"], summary["exit_reason"]


def _free_base() -> int:
    return 20000 + (os.getpid() % 97) * 200


@pytest.mark.slow
def test_launch_four_agents_fly_a_circle_mission_end_to_end(tmp_path):
    from mcap.reader import make_reader

    from sim.launch import LaunchConfig, run_launch

    s = run_launch(LaunchConfig(agents=4, task="circle", time_limit_s=40, base_port=_free_base()), tmp_path,
                   progress=open(os.devnull, "w"))
    assert s["violation_steps"] == 0 and s["min_separation_m"] >= 0.5, s  # ground truth, every physics step
    assert s["physics_steps"] > 5000
    assert s["all_covered"] and s["coverage_time_s"] is not None and s["uncovered_at_end"] == []
    assert s["clean_shutdown"] and set(s["agent_phases_at_end"].values()) == {"landed"}
    assert s["missed_ticks_pct_max"] < 5.0
    # the GATP rounds' Table I, as the daemons measured it
    assert s["planner"].startswith("GATP") and s["planner_rounds_median"] > 0
    assert 0 < s["planner_inference_ms_median"] < 100 and 0 < s["planner_comm_delay_ms_median"] < 150
    assert 0 < s["planner_layers_full_fraction_min"] <= 1.0
    for f in ("summary.json", "trajectories.png", "run.mcap", "sim/summary.json", "agent1.log"):
        assert (tmp_path / f).stat().st_size > 0, f
    with open(tmp_path / "run.mcap", "rb") as fh:
        topics = {ch.topic for ch in make_reader(fh).get_summary().channels.values()}
    assert {"/vehicle1/pose", "/vehicle4/pose", "/agent1/events"} <= topics


@pytest.mark.slow
def test_launch_embedding_delay_reaches_the_rounds_of_the_daemons(tmp_path):
    """The delay study's impairment acts on the daemons' rounds (the callback bridge must not bypass
    it): 0.15 s on each embedding shows as >= 150 ms per layer, and the swarm still flies safely."""
    from sim.launch import LaunchConfig, run_launch

    # the daemons also fly the second NMPC QP path here (CasADi's conic), through their TOML
    s = run_launch(LaunchConfig(agents=3, task="circle", time_limit_s=30, base_port=_free_base() + 100,
                                emb_delay_s=0.15, layer_deadline_s=0.25, qp_interface="casadi"), tmp_path,
                   progress=open(os.devnull, "w"))
    assert s["violation_steps"] == 0 and s["min_separation_m"] >= 0.5, s
    assert s["planner_rounds_median"] > 0
    assert 150 <= s["planner_comm_delay_ms_median"] < 250, s["planner_comm_delay_ms_median"]
    assert 'qp_interface = "casadi"' in (tmp_path / "agent1.toml").read_text()
    with pytest.raises(ValueError, match="qp-interface"):
        LaunchConfig(qp_interface="fast")


@pytest.mark.slow
def test_clock_offsets_are_measured_and_a_large_one_blocks_takeoff(tmp_path):
    from sim.launch import LaunchConfig, run_launch

    base = _free_base()
    s = run_launch(LaunchConfig(agents=2, task="circle", time_limit_s=30, base_port=base, clock_offset_s=(0.0, 0.010)),
                   tmp_path / "small", progress=open(os.devnull, "w"))
    r1 = json.loads((tmp_path / "small" / "agent1.json").read_text())
    r2 = json.loads((tmp_path / "small" / "agent2.json").read_text())
    assert abs(r1["clock_offsets_ms"]["2"] - 10.0) <= 5.0 and abs(r2["clock_offsets_ms"]["1"] + 10.0) <= 5.0
    assert s["all_covered"] and s["violation_steps"] == 0
    s = run_launch(LaunchConfig(agents=2, task="circle", time_limit_s=30, base_port=base, clock_offset_s=(0.0, 0.050)),
                   tmp_path / "large", progress=open(os.devnull, "w"))
    assert s["end_reason"].startswith("every agent refuses takeoff") and "swarm-clock offset" in s["end_reason"]
    assert set(s["refusals"]) == {"1", "2"} and all("exceeds 20 ms" in w for w in s["refusals"].values())
    assert set(s["agent_phases_at_end"].values()) == {"ready"}
    assert np.isfinite(s["wall_s"])


def test_mission_and_command_clis_reach_a_running_daemon(rig, tmp_path):
    rig.daemon(0)
    goals = tmp_path / "goals.json"
    goals.write_text("[[7.0, 5.0]]")
    peer = ["--swarm", "t", "--peer", f"tcp/127.0.0.1:{rig.zp}"]
    m = subprocess.run([sys.executable, "-m", "agent.cli", "mission", "--task", "file", "--goals-file", str(goals),
                        "--agents", "1", "--id", "cli-1", "--wait", "30", *peer],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert m.returncode == 0 and "1/1 daemons have it" in m.stdout, m.stdout + m.stderr
    rig.wait_phase({"flying"}, 60)
    c = subprocess.run([sys.executable, "-m", "agent.cli", "command", "land", "--target", "1", *peer],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert c.returncode == 0 and "acknowledged by [1]" in c.stdout, c.stdout + c.stderr
    rig.wait_phase({"landed"}, 40)
    bad = subprocess.run([sys.executable, "-m", "agent.cli", "mission", "--task", "circle", "--agents", "3",
                          "--swarm", "t"], capture_output=True, text=True, timeout=60, env=ENV)
    assert bad.returncode == 2 and "give --peer" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_ctrl_c_lands_every_vehicle_then_stops_daemons_and_simulator_without_orphans(tmp_path):
    base = _free_base() + 100
    p = subprocess.Popen([sys.executable, "-m", "agent.cli", "launch", "--agents", "3", "--task", "zone",
                          "--time-limit", "60", "--base-port", str(base), "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV, start_new_session=True)
    bus = open_backend(SessionConfig(connect=(f"tcp/127.0.0.1:{base + 150}",), lease_ms=1000))
    sub = bus.subscribe(keys.all_of("launch", "status"), capacity=1024)
    flying: set[int] = set()
    end = time.monotonic() + 90
    while time.monotonic() < end and len(flying) < 3:
        for _key, payload in sub.drain():
            st = decode(payload, expected=Status)
            if st.info.get("phase") == "flying":
                flying.add(st.vehicle_id)
        time.sleep(0.1)
    sub.close()
    bus.close()
    assert flying == {1, 2, 3}
    children = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
    assert len(children) == 4  # three daemons and the simulator
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert "interrupted: every vehicle lands under control" in out
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["end_reason"] == "interrupted" and s["violation_steps"] == 0
    assert set(s["agent_phases_at_end"].values()) == {"landed"}, s["agent_phases_at_end"]
    final = json.loads((tmp_path / "sim" / "summary.json").read_text())["final_state"]
    assert all(v["landed"] and not v["armed"] for v in final)
    time.sleep(0.5)
    alive = [c for c in children if subprocess.run(["kill", "-0", c], capture_output=True).returncode == 0]
    assert alive == []  # every daemon and the simulator are gone


def _two_hosts(tmp_path, offset_s: float, base: int) -> tuple[dict, dict]:
    common = [sys.executable, "-m", "agent.cli", "launch", "--agents", "4", "--task", "circle", "--time-limit", "40"]
    a = subprocess.Popen([*common, "--host-vehicles", "1-2", "--base-port", str(base), "--out", str(tmp_path / "a")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=ENV, start_new_session=True)
    b = subprocess.Popen([*common, "--host-vehicles", "3-4", "--base-port", str(base + 200), "--peer",
                          f"tcp/127.0.0.1:{base + 150}", "--clock-offset", str(offset_s), "--out", str(tmp_path / "b")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=ENV, start_new_session=True)
    try:
        a.wait(240)
        b.wait(60)
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(120)
    return (json.loads((tmp_path / "a" / "summary.json").read_text()),
            json.loads((tmp_path / "b" / "summary.json").read_text()))


@pytest.mark.slow
def test_two_launch_hosts_fly_one_mission_and_bound_their_clocks(tmp_path):
    base = _free_base() + 2000
    sa, sb = _two_hosts(tmp_path / "ten", 0.010, base)
    for s in (sa, sb):
        assert s["violation_steps"] == 0 and s["min_separation_all_hosts_20hz_m"] >= 0.5, s
        assert s["all_covered"], s["end_reason"]  # coverage from the union of both hosts' ground truth
    assert sa["host_vehicles"] == [1, 2] and sb["host_vehicles"] == [3, 4]
    r1 = json.loads((tmp_path / "ten" / "a" / "agent1.json").read_text())
    r3 = json.loads((tmp_path / "ten" / "b" / "agent3.json").read_text())
    assert abs(r1["clock_offsets_ms"]["3"] - 10.0) <= 5.0 and abs(r1["clock_offsets_ms"]["4"] - 10.0) <= 5.0
    assert abs(r3["clock_offsets_ms"]["1"] + 10.0) <= 5.0
    sa, sb = _two_hosts(tmp_path / "fifty", 0.050, base)
    assert set(sb["refusals"]) == {"3", "4"} and all("exceeds 20 ms" in w for w in sb["refusals"].values())
    assert set(sb["agent_phases_at_end"].values()) == {"ready"} and sa["violation_steps"] == 0


def _garbage(rng: np.random.Generator) -> bytes:
    import msgpack

    kind = rng.integers(0, 7)
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 200)))
    if kind == 1:
        return msgpack.packb([1, "beacon", {"id": 2, "seq": 1, "t": float("nan"), "p": [0, 0, 0], "v": [0, 0, 0],
                                            "mode": 1}])
    if kind == 2:
        return msgpack.packb([1, "beacon", {"id": 2, "seq": 1, "t": time.time(), "p": [1e308, "x", None],
                                            "v": [0, 0], "mode": "fast"}])
    if kind == 3:
        return msgpack.packb([9, "cmd", {"id": -1, "seq": 1, "t": time.time(), "cmd": "land", "from": "x"}])
    if kind == 4:
        return msgpack.packb([1, "cmd", {"id": -1, "seq": 1, "t": time.time(), "cmd": "selfdestruct", "from": "x"}])
    if kind == 5:
        return msgpack.packb([1, "mission", {"mid": "evil", "seq": 1, "t": time.time(), "task": "file",
                                             "goals": [[float("inf"), 0]] * 3, "alt": 2.0, "limit": 10.0}])
    return msgpack.packb([1, "emb", {"id": 2, "round": 1, "layer": 0, "seq": 1, "t": time.time(), "h": b"\0" * 3}])


def test_a_flying_daemon_shrugs_off_malformed_traffic_on_every_key(rig, tmp_path):
    p = rig.daemon(0)
    rig.wait_phase({"flying"}, 60, publish_mission=True)
    time.sleep(3.0)  # at the goal, holding
    before = rig.poll_status()
    rng = np.random.default_rng(7)
    t_end = time.monotonic() + 5.0
    sent = 0
    while time.monotonic() < t_end:
        stream = ["beacon", "emb", "cmd", "mission", "ping", "pong", "status"][sent % 7]
        ident = ["1", "2", "*x", "99999"][int(rng.integers(0, 4))]
        try:
            rig.bus.publish(f"swarmd/t/{stream}/{ident}", _garbage(rng))
        except Exception:  # a key Zenoh itself refuses ('*' in a concrete key) is not the daemon's business
            pass
        sent += 1
        time.sleep(0.002)
    time.sleep(1.0)
    after = rig.poll_status()
    assert p.poll() is None and after["phase"] == "flying" and after["healthy"], after
    assert after["mission"] == before["mission"] and after["last_command"] == ""  # nothing acted upon
    assert abs(after["n_m"] - before["n_m"]) < 0.3 and abs(after["e_m"] - before["e_m"]) < 0.3
    p.send_signal(signal.SIGTERM)
    assert p.wait(60) == 0
    report = json.loads((tmp_path / "agent0.json").read_text())
    assert report["phase"] == "landed" and sum(report["neighbours_rejected"].values()) > 0
    assert "Traceback" not in (tmp_path / "agent0.log").read_text()
    assert sent > 1000
