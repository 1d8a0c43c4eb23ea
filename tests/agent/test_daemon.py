"""The daemon as a user runs it: real processes, real Zenoh on 127.0.0.1, the simulator over MAVLink/UDP."""

import json
import os
import re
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
    ("[control]\nnodes = 100", "agent.control: nodes must be in [3, 60]"),
    ("[control]\nhorizon_s = 9", "agent.control: horizon_s must be in [0.2, 5]"),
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
    ('[security]\nca_cert = "ca.pem"\ncert = "v.pem"', "give all three (the swarm's TLS) or none"),
    ('[security]\ntls_operators = ["alice"]', "tls_operators needs the swarm's TLS"),
    ('[transport]\nconnect = ["tcp/127.0.0.1:7447"]\n[security]\nca_cert = "c"\ncert = "v"\nkey = "k"',
     "endpoint 'tcp/127.0.0.1:7447' is not TLS"),
    ('[transport]\nmulticast_scouting = true\n[security]\nca_cert = "c"\ncert = "v"\nkey = "k"',
     "multicast_scouting must be false with the swarm's TLS"),
])
def test_a_bad_config_file_gives_one_clear_error_line(tmp_path, capsys, text, message):
    f = tmp_path / "drone.toml"
    f.write_text(text + "\n")
    assert agent_main(["--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert err[0].startswith("swarmd agent: config error:")


def test_a_daemon_with_another_vehicles_or_a_missing_certificate_does_not_start(tmp_path):
    """docs/security.md#transport: it never starts half-secured, or as someone else; one line naming the file."""
    from transport import pki

    pki.init_ca(tmp_path, "lab")
    v3 = pki.issue(tmp_path, "vehicle", "3")
    for cert, key, why in ((v3.cert, v3.key, "vehicle-3.pem: this is swarmd.lab.vehicle.3's certificate, not "
                                            "swarmd.lab.vehicle.4"),
                           (str(tmp_path / "gone.pem"), v3.key, "gone.pem: no such file")):
        f = tmp_path / "drone.toml"
        f.write_text(f'id = 4\nswarm = "lab"\n[transport]\nconnect = ["tls/127.0.0.1:1"]\n[security]\n'
                     f'ca_cert = "{v3.ca_cert}"\ncert = "{cert}"\nkey = "{key}"\n')
        p = subprocess.run([sys.executable, "-m", "agent.daemon", "--config", str(f)], capture_output=True,
                           text=True, timeout=60)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and why in lines[0], p.stderr
        assert lines[0].startswith("swarmd agent: security:")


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


def test_notify_ready_and_watchdog_then_sighup_reloads_and_sigterm_lands_while_beaconing(rig, tmp_path):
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
    p.send_signal(signal.SIGHUP)  # systemctl reload: the session restarted in flight, the vehicle flies on
    time.sleep(2.0)
    assert p.poll() is None and rig.poll_status()["phase"] == "flying"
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
    assert any(e["kind"] == "reload" and e["text"].startswith("Zenoh session restarted") for e in report["events"])
    # it kept beaconing all the way down, flagged as landing
    assert modes.count(int(NeighbourMode.LANDING)) >= 20, modes[:10]
    assert max(alts) > 1.5 and min(alts) < 0.2
    sock.close()


def test_mission_and_command_clis_reach_a_running_daemon(rig, tmp_path):
    """A daemon with an operator's key and a deny list: `swarmd mission`, `swarmd status` and `swarmd command`
    (signed with that key) reach it over Zenoh, and `swarmd command deny-list` pushes a new signed list that it
    writes over its file and reloads with, in flight."""
    from transport import revocation
    from transport.signing import Signer, write_operator_key

    priv, pub = write_operator_key(tmp_path / "ops", "alice")
    listed = tmp_path / "revoked.json"
    revocation.write(listed, revocation.sign("t", [], 1, Signer.from_file(priv)))
    toml = tmp_path / "drone1.toml"
    toml.write_text(f'[security]\noperator_keys = ["{pub}"]\nrevoked = "{listed}"\n'
                    f'replay_state = "{tmp_path / "replay.json"}"\n')
    rig.daemon(0, extra=("--config", str(toml)))
    goals = tmp_path / "goals.json"
    goals.write_text("[[7.0, 5.0]]")
    peer = ["--swarm", "t", "--peer", f"tcp/127.0.0.1:{rig.zp}"]
    m = subprocess.run([sys.executable, "-m", "agent.cli", "mission", "--task", "file", "--goals-file", str(goals),
                        "--agents", "1", "--id", "cli-1", "--wait", "30", "--key", str(priv), *peer],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert m.returncode == 0 and "1/1 daemons have it" in m.stdout, m.stdout + m.stderr
    rig.wait_phase({"flying"}, 60)
    st = subprocess.run([sys.executable, "-m", "agent.cli", "status", "--expect", "1-2", *peer],
                        capture_output=True, text=True, timeout=60, env=ENV)
    assert st.returncode == 1, st.stdout + st.stderr  # vehicle 2 is expected but nobody runs it
    assert "vehicle 1: flying, 0 neighbours" in st.stdout and "mission cli-1" in st.stdout, st.stdout
    assert "no status from vehicles 2 in 3 s" in st.stdout
    pushed = tmp_path / "pki-revoked.json"  # what `swarmd keys revoke --vehicle 3` writes on the operator's side
    revocation.write(pushed, revocation.sign("t", ["swarmd.t.vehicle.3"], 2, Signer.from_file(priv)))
    d = subprocess.run([sys.executable, "-m", "agent.cli", "command", "deny-list", "--list", str(pushed), *peer],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert d.returncode == 0 and "revoking swarmd.t.vehicle.3) taken by [1]" in d.stdout, d.stdout + d.stderr
    assert revocation.parse(listed.read_text()).seq == 2  # kept for the daemon's next start
    wrong = subprocess.run([sys.executable, "-m", "agent.cli", "command", "deny-list", "--list", str(pushed),
                            "--swarm", "other", "--peer", f"tcp/127.0.0.1:{rig.zp}"],
                           capture_output=True, text=True, timeout=60, env=ENV)
    assert wrong.returncode == 2 and "not --swarm 'other'" in wrong.stderr and "Traceback" not in wrong.stderr
    c = subprocess.run([sys.executable, "-m", "agent.cli", "command", "land", "--target", "1", "--key", str(priv),
                        *peer], capture_output=True, text=True, timeout=60, env=ENV)
    assert c.returncode == 0 and "acknowledged by [1]" in c.stdout, c.stdout + c.stderr
    rig.wait_phase({"landed"}, 40)
    log = (tmp_path / "agent0.log").read_text()
    assert re.search(r"reload: Zenoh session restarted .*revoked: swarmd\.t\.vehicle\.3", log), log[-2000:]
    bad = subprocess.run([sys.executable, "-m", "agent.cli", "mission", "--task", "circle", "--agents", "3",
                          "--swarm", "t"], capture_output=True, text=True, timeout=60, env=ENV)
    assert bad.returncode == 2 and "give --peer" in bad.stderr and "Traceback" not in bad.stderr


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


def test_a_flying_daemon_shrugs_off_malformed_traffic_and_its_restart_after_a_crash_only_observes(rig, tmp_path):
    """Scenario 7 (malformed and oversized messages on every key) with the daemon's own live Foxglove view served
    and watched (swarmd agent --foxglove) throughout; then scenario 12's restart: the daemon is killed in flight
    (a crash: PX4 loses offboard and holds), and a daemon started beside the flying vehicle only observes, beacons
    so, and on SIGTERM has PX4 land it and exits only once it is disarmed. One flight for both (CI's budget)."""
    from tests.foxglove_client import watch

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    first = rig.daemon(0, extra=("--foxglove", f"127.0.0.1:{port}"))
    rig.wait_phase({"flying"}, 60, publish_mission=True)
    seen = watch(port, lambda s: {"vehicle1", "goals", "path1", "subgoal1"} <= set(s["entities"]), 20.0)
    assert len(seen["entities"]["path1"].lines[0].points) == 11 and not seen["info"].get("capabilities")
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
    assert first.poll() is None and after["phase"] == "flying" and after["healthy"], after
    assert after["mission"] == before["mission"] and after["last_command"] == ""  # nothing acted upon
    assert abs(after["n_m"] - before["n_m"]) < 0.3 and abs(after["e_m"] - before["e_m"]) < 0.3
    assert sent > 1000
    log = (tmp_path / "agent0.log").read_text()
    assert "Traceback" not in log and "live view: Foxglove, open connection" in log and "view stopped" not in log
    assert re.search(r"vehicle 1 beacons: \w+.*\(\d+ so far\)", log), log[-2000:]  # refused and counted

    os.killpg(first.pid, signal.SIGKILL)  # a crash: PX4 loses offboard and holds
    first.wait()
    time.sleep(0.5)
    rig.status.drain()  # the dead daemon's last words
    rig.last = {}
    second = rig.daemon(1)
    st = rig.wait_phase({"observe_only", "ready", "flying", "takeoff"}, 40, publish_mission=True)
    assert st["phase"] == "observe_only", st
    t_end = time.monotonic() + 4.0
    phases = set()
    while time.monotonic() < t_end:  # the mission is there; it still must not take control
        rig.mission()
        phases.add(rig.poll_status().get("phase"))
        time.sleep(0.3)
    assert phases == {"observe_only"}, phases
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


@pytest.mark.full  # the long form: a live daemon (28 s); CI runs tests/agent/test_planner.py's form of it
def test_a_300_ms_gatp_inference_does_not_hold_the_control_loop(rig, tmp_path):
    """docs/faults.md scenario 15, live: every GATP inference 300 ms slower (fault injection). The planner runs on
    the daemon's worker thread, so the 25 Hz control loop misses no more ticks than it does flying normally, the
    subgoals still arrive (the last one kept meanwhile), and the vehicle reaches its goal and lands."""
    cfg = tmp_path / "slow.toml"
    cfg.write_text("[planner]\ninject_inference_delay_s = 0.3\n")
    p = rig.daemon(0, extra=["--planner", "gatp", "--config", str(cfg)])
    rig.wait_phase({"flying"}, 60, publish_mission=True)
    time.sleep(6.0)
    st = rig.poll_status()
    assert abs(st["n_m"] - 7.0) < 0.5 and abs(st["e_m"] - 5.0) < 0.5, st  # at the goal the slow planner chose
    p.send_signal(signal.SIGTERM)
    assert p.wait(60) == 0
    report = json.loads((tmp_path / "agent0.json").read_text())
    assert report["phase"] == "landed" and not report["armed_at_exit"]
    pl, ticks = report["planner"], report["ticks"]
    print("planner", pl, "ticks", ticks)
    assert pl["kind"] == "gatp" and pl["off_loop"] and pl["errors"] == 0 and pl["rounds"] >= 3, pl
    assert pl["tick_ms_max"] >= 900.0 and pl["busy_ticks"] > 50, pl  # the worker did wait 3 x 300 ms a round
    assert ticks["late"] <= 5 and ticks["missed_pct"] < 1.0, ticks


def test_the_control_sections_nmpc_defaults_and_ranges_are_the_nmpcs_own():
    """One source per default: the daemon's [control] nodes and horizon default to NmpcConfig's and are checked by
    it; horizon_s is settable from the TOML and reaches the controller."""
    from agent.config import ControlSection, load_agent_config
    from agent.daemon import flight_session
    from flight.nmpc import NmpcConfig

    assert (ControlSection().nodes, ControlSection().horizon_s) == (NmpcConfig().nodes, NmpcConfig().horizon_s)
    cfg = load_agent_config(None, **{"control.horizon_s": 2.0, "control.nodes": 12})
    assert cfg.control.nmpc == NmpcConfig(nodes=12, horizon_s=2.0)
    s = flight_session(cfg)
    assert (s.ctrl.cfg.nmpc.nodes, s.ctrl.cfg.nmpc.horizon_s) == (12, 2.0)
    from agent.configtree import ConfigError

    with pytest.raises(ConfigError, match=r"agent\.control: nodes must be"):
        load_agent_config(None, **{"control.nodes": 2})


def test_the_agent_tree_holds_the_flight_and_round_configs_the_daemon_flies():
    """One object, not copies that agree: the controller, its NMPC and barrier, the link and the planner's rounds
    that a daemon builds are the config tree's own objects; and the take-off clock limit is the bound the barrier
    budgets (they were two defaults that only agreed: a limit raised to 50 ms left the radius budgeting 20 ms)."""
    from agent.config import SafetySection, load_agent_config
    from agent.daemon import flight_session, make_planner
    from flight.safety import SafetyConfig, design
    from transport.backend import MemoryBackend

    cfg = load_agent_config(None, **{"id": 3, "transport.backend": "memory", "planner.kind": "hungarian",
                                     "safety.clock_offset_limit_s": 0.05, "safety.estimator": "px4-sih"})
    s = flight_session(cfg)
    assert s.ctrl.cfg is cfg.controller
    assert s.ctrl.cfg.nmpc is cfg.control.nmpc and s.ctrl.cfg.safety is cfg.safety.barrier
    assert s.link.cfg is cfg.link_config and cfg.link_config.sysid == 3
    assert cfg.controller.rate_hz == cfg.control.rate_hz == cfg.link_config.odometry_hz
    assert cfg.safety.barrier.clock_offset_bound_s == 0.05 and cfg.safety.barrier.estimator == "px4-sih"
    assert SafetySection().clock_offset_limit_s == SafetyConfig().clock_offset_bound_s
    wider = design(cfg.safety.barrier).d_eff_m - design(SafetyConfig.for_estimator("px4-sih")).d_eff_m
    assert wider == pytest.approx(cfg.controller.v_max_mps * 0.03, abs=1e-6)  # 30 ms more at v_max
    n0, e0, n1, e1 = cfg.area_ne_m
    m = cfg.control.fence_margin_m
    assert cfg.controller.fence_lo_ned_m[:2] == (n0 - m, e0 - m)
    assert cfg.controller.fence_hi_ned_m[:2] == (n1 + m, e1 + m)

    gatp = load_agent_config(None, **{"transport.backend": "memory", "planner.period_s": 0.4})
    planner = make_planner(gatp, MemoryBackend("one-object-tree"))
    assert planner.cfg is gatp.planner.rounds and planner.engine.cfg is gatp.planner.rounds
    assert gatp.planner.rounds.period_s == 0.4
    from types import SimpleNamespace

    from flight.nmpc import NmpcConfig

    with pytest.raises(ValueError, match="another NMPC config"):  # a shared solver must be the tree's NMPC
        flight_session(cfg, nmpc=SimpleNamespace(cfg=NmpcConfig(nodes=8)))


def test_the_operator_clis_refuse_tls_material_that_is_not_an_operators_in_one_line(tmp_path):
    from transport import pki

    pki.init_ca(tmp_path, "lab")
    v3 = pki.issue(tmp_path, "vehicle", "3")
    cases = [(["--tls-cert", v3.cert], "give all three"),
             (["--tls-ca", v3.ca_cert, "--tls-cert", v3.cert, "--tls-key", v3.key], "not an operator's"),
             (["--tls-ca", v3.ca_cert, "--tls-cert", v3.key, "--tls-key", v3.key], "not a PEM certificate")]
    for extra, why in cases:
        p = subprocess.run([sys.executable, "-m", "agent.cli", "command", "land", "--swarm", "lab", "--peer",
                            "tls/127.0.0.1:1", *extra], capture_output=True, text=True, timeout=60, env=ENV)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and why in lines[0], p.stderr


@pytest.mark.parametrize("name", ["drone-serial.example.toml", "drone-udp.example.toml"])
def test_the_shipped_drone_examples_load(name):
    from pathlib import Path

    from agent.config import load_agent_config

    cfg = load_agent_config(Path(__file__).resolve().parents[2] / "deploy" / name)
    assert cfg.swarm and cfg.security.tls_files is None  # plain until the operator adds the swarm's keys


def test_the_link_signing_key_is_read_from_its_file_and_refused_in_one_line(tmp_path):
    """[link] signing_key_file: the key reaches the daemon's link; a missing or malformed file, or both forms at
    once, is a config error naming it."""
    from agent.config import load_agent_config
    from agent.configtree import ConfigError
    from agent.daemon import flight_session
    from flight.mavlink_io import write_signing_key

    key = write_signing_key(tmp_path / "mavlink.key")
    assert (tmp_path / "mavlink.key").stat().st_mode & 0o777 == 0o600
    cfg = load_agent_config(None, **{"link.signing_key_file": str(tmp_path / "mavlink.key")})
    assert flight_session(cfg).link.cfg.signing_key_hex == key
    (tmp_path / "bad.key").write_text("not hex\n")
    for overrides, why in (({"link.signing_key_file": str(tmp_path / "none.key")}, "No such file"),
                           ({"link.signing_key_file": str(tmp_path / "bad.key")}, "not 64 hex characters"),
                           ({"link.signing_key_file": str(tmp_path / "mavlink.key"), "link.signing_key_hex": key},
                            "not both")):
        with pytest.raises(ConfigError) as e:
            load_agent_config(None, **overrides)
        assert why in str(e.value) and "link" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match="exists"):
        write_signing_key(tmp_path / "mavlink.key")
