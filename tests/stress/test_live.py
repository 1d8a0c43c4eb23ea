"""``swarmd stress --live``: scenarios flown as real launches, faults on real processes and links.

The end-to-end cases fly real daemons, the simulator and Zenoh on this machine (4 drones, about a minute
each); the partition case needs root for its network namespaces (CI runs as root)."""

import json
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from stress.cli import main
from stress.live import LiveTimeline, check_live
from stress.scenario import load_scenario

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root (CI runs as root)")
# the long forms (a live launch each, 37-55 s): `python -m pytest -m full` runs them; the default run (CI) keeps
# one live fault flight (freeze, kill, Ctrl-C) and the harness forms of the rest (docs/faults.md#ci)
full = pytest.mark.full


def _toml(tmp_path, body: str, name: str = "live", time_limit_s: float = 40) -> str:
    f = tmp_path / f"{name}.toml"
    f.write_text(f'name = "{name}"\ntasks = ["circle"]\nagents = 4\nseeds = 1\ntime_limit_s = {time_limit_s}\n'
                 + body)
    return str(f)


@pytest.mark.parametrize("args, says", [
    (["clock-skew", "--live"], "scenario.timeline[0].event: 'clock-skew' is harness-only"),
    (["estimate-fault", "--live"], "scenario.timeline[0].event: 'estimate-freeze' is harness-only"),
    (["smoke", "--live", "--set", "network.range_m=20"], "scenario.network.range_m: radio range is harness-only"),
    (["partition", "--live", "--no-netns"], "a live partition cuts a real link, which needs network namespaces"),
    (["link-loss", "--live", "--no-netns"], "a live link-loss cuts a real link"),
    (["smoke", "--live", "--jobs", "2"], "--live flies one run at a time"),
    (["smoke", "--foxglove"], "--foxglove needs --live"),
    (["insider"], "scenario.timeline[0].event: 'insider' is live-only"),
    (["hang-one"], "scenario.timeline[0].event: 'hang' is live-only"),
    (["session-restart"], "scenario.timeline[0].event: 'session-restart' is live-only"),
])
def test_what_a_live_run_cannot_do_is_refused_in_one_line(args, says, capsys, tmp_path):
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1, err
    assert not (tmp_path / "o" / "runs").exists()  # nothing started


def test_live_and_harness_runs_never_mix_in_one_folder(capsys, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "scenario.json").write_text(json.dumps({"mode": "harness"}))
    assert main(["smoke", "--live", "--out", str(out)]) == 2
    assert "holds harness runs" in capsys.readouterr().err


class _Control:
    """Records what the timeline asks of a launch (the adapter, swarm.launch.LaunchControl, acts)."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def signal(self, vid, sig):
        self.calls.append(("signal", vid, sig))
        return True

    def cut(self, a, b, cut):
        self.calls.append(("cut", a, b, cut))

    def insider(self, vid, duration_s, rate_hz, seed):
        self.calls.append(("insider", vid, duration_s, rate_hz))

    def stop_insiders(self):
        self.calls.append(("stop_insiders",))
        return [{"sent": 1}] if any(c[0] == "insider" for c in self.calls) else []


def test_the_timeline_acts_at_its_times_and_undoes_everything_on_release():
    sc = load_scenario("partition", ["agents=4", "timeline=[{after_active_s = 1.0, event = 'partition', "
                                     "side = [1], duration_s = 2.0}, {after_active_s = 1.5, event = 'freeze', "
                                     "vehicle = 4, duration_s = 10.0}, {after_active_s = 2.0, event = 'kill', "
                                     "vehicle = 3}, {after_active_s = 2.5, event = 'link-loss', vehicle = 2, "
                                     "duration_s = 1.0}]"])
    tl, ctl = LiveTimeline(sc.timeline, 4), _Control()
    mon = SimpleNamespace(active_at=None, pos=np.array([[0.0, 0.0, -2.0]] * 4), pos_at_end=None)
    tl.step(5.0, mon, ctl)
    assert ctl.calls == []  # nothing before the mission is active
    mon.active_at = 10.0
    tl.step(10.9, mon, ctl)
    assert ctl.calls == []
    tl.step(11.0, mon, ctl)  # the partition: vehicle 1 from each of the others, both ways inside cut()
    assert ctl.calls == [("cut", 1, 2, True), ("cut", 1, 3, True), ("cut", 1, 4, True)]
    tl.step(11.6, mon, ctl)  # the freeze, at 2.0 m
    mon.pos[3, 2] = -1.7  # the frozen vehicle sinks
    tl.step(12.0, mon, ctl)
    assert ("signal", 4, signal.SIGSTOP) in ctl.calls and ("signal", 3, signal.SIGKILL) in ctl.calls
    mon.pos[3, 2] = -1.5
    tl.step(12.6, mon, ctl)  # link-loss of 2 (its namespace and the root's), and the heal at 13.0 not yet
    assert ctl.calls[-1] == ("cut", 2, None, True)
    tl.step(13.0, mon, ctl)
    assert ctl.calls[-3:] == [("cut", 1, 2, False), ("cut", 1, 3, False), ("cut", 1, 4, False)]
    ctl.calls.clear()
    tl.release(ctl)  # the run ends with vehicle 4 frozen and 2's link cut: both undone before the daemons stop
    assert sorted(ctl.calls, key=str) == sorted([("signal", 4, signal.SIGCONT), ("cut", 2, None, False),
                                                 ("stop_insiders",)], key=str)
    rep = tl.report()
    assert rep["fault_height_loss_m"]["4"] == pytest.approx(0.5)
    assert rep["fault_touched_ground"] == []
    assert [e["event"] for e in rep["faults_injected"]] == ["partition", "freeze", "kill", "link-loss", "heal",
                                                             "resume", "link-back"]


def test_a_hang_is_continued_at_release_and_the_swarms_own_landing_is_no_fault_but_a_killed_ones_hold_is():
    sc = load_scenario("hang-one", ["agents=4", "timeline=[{after_active_s = 1.0, event = 'hang', vehicle = 2}, "
                                    "{after_active_s = 1.0, event = 'kill', vehicle = 3}, {after_active_s = 1.0, "
                                    "event = 'insider', vehicle = 4, duration_s = 5.0, rate_hz = 500.0}]"])
    tl, ctl = LiveTimeline(sc.timeline, 4), _Control()
    mon = SimpleNamespace(active_at=0.0, pos=np.array([[0.0, 0.0, -2.0]] * 4), pos_at_end=None)
    tl.step(1.0, mon, ctl)
    assert ("signal", 2, signal.SIGSTOP) in ctl.calls and ("insider", 4, 5.0, 500.0) in ctl.calls
    mon.pos[1, 2], mon.pos[2, 2] = -1.8, -1.9
    tl.step(2.0, mon, ctl)
    mon.pos_at_end = mon.pos.copy()  # the mission ended: the swarm lands, vehicle 2's restarted daemon with it
    mon.pos[1, 2], mon.pos[2, 2] = 0.0, -1.0
    tl.step(3.0, mon, ctl)
    tl.release(ctl)
    assert ("signal", 2, signal.SIGCONT) in ctl.calls
    rep = tl.report()
    assert rep["fault_height_loss_m"] == {"2": pytest.approx(0.2), "3": pytest.approx(1.0)}
    assert rep["fault_touched_ground"] == [] and rep["insiders"] == [{"sent": 1}]


def test_check_live_accepts_what_it_can_fly():
    check_live(load_scenario("kill-one", []), netns=False)
    check_live(load_scenario("freeze-one", []), netns=False)
    check_live(load_scenario("partition", []), netns=True)
    check_live(load_scenario("loss", []), netns=False)  # the daemons' own impairment wrapper
    check_live(load_scenario("insider", []), netns=False)


def _run(tmp_path, scenario: str, *extra: str) -> dict:
    out = tmp_path / "out"
    rc = main([scenario, "--live", "--out", str(out), *extra])
    (f,) = (out / "runs").glob("*.json")
    r = json.loads(f.read_text())
    assert rc == 0, r
    assert r["mode"] == "live" and r["violation_steps"] == 0 and r["armed_at_end_unexpected"] == []
    assert r["agents_reported"] == 4 and r["physics_steps"] > 1000
    assert "Live: the real daemons" in (out / "summary.md").read_text()
    return r


def _log_times(folder, pattern: str) -> list[float]:
    from datetime import datetime

    out = []
    for f in sorted(folder.glob("agent*.log")):
        for line in f.read_text().splitlines():
            if pattern in line:
                out.append(datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp())
    return out


@full
@needs_root
def test_a_live_partition_cuts_the_halves_and_they_rejoin_within_seconds_of_the_heal(tmp_path):
    f = _toml(tmp_path, '[[timeline]]\nafter_active_s = 2.0\nevent = "partition"\nside = [1, 2]\n'
                        'duration_s = 8.0\n')
    r = _run(tmp_path, f)
    assert r["netns"] is True
    events = [e["event"] for e in r["faults_injected"]]
    assert events == ["partition", "heal"]
    cut_at, heal_at = r["faults_injected"][0]["t_s"], r["faults_injected"][1]["t_s"]
    assert heal_at - cut_at == pytest.approx(8.0, abs=0.3)
    folder = tmp_path / "out" / "live" / "circle-D0-s2000"
    holds = _log_times(folder, "silence: holding")
    resumed = _log_times(folder, "silence: every silent neighbour heard again")
    assert len(holds) >= 4 and len(resumed) >= 4  # every daemon found its half cut off, and came back
    # after the heal each half hears the other again within seconds: the daemons reconnect on their configured
    # endpoints (on gossip alone this took 30 s)
    assert max(resumed) - min(holds) < 8.0 + 5.0, (min(holds), max(resumed))
    assert r["all_covered"], r["end_reason"]


def test_a_live_freeze_and_kill_then_ctrl_c_land_the_swarm_record_no_result_and_leave_no_vehicle_falling(tmp_path):
    """Faults 1 and 2 live (SIGKILL, SIGSTOP/SIGCONT), then Ctrl-C on the stress run: the swarm lands under control,
    the interrupted run is not a result, and only the vehicle whose daemon was killed is left armed (in PX4's Hold:
    nobody is there to land it)."""
    f = _toml(tmp_path, '[[timeline]]\nafter_active_s = 2.0\nevent = "freeze"\nvehicle = 2\nduration_s = 3.0\n'
                        '[[timeline]]\nafter_active_s = 3.0\nevent = "kill"\nvehicle = 4\n')
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "agent.cli", "stress", f, "--live", "--no-netns", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    folder = out / "live" / "circle-D0-s2000"
    end = time.monotonic() + 150
    while time.monotonic() < end and not _log_times(folder, "vehicle 4 left (liveliness)"):
        time.sleep(0.5)  # the kill is seen by the others (at +3 s; the frozen vehicle resumes at +5 s)
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    text, _ = p.communicate(timeout=150)
    assert p.returncode == 130, text[-2000:]
    assert list((out / "runs").glob("*.json")) == []  # an interrupted run is not a result
    s = json.loads((folder / "summary.json").read_text())
    assert s["violation_steps"] == 0 and s["end_reason"] == "interrupted"
    assert [e["event"] for e in s["faults_injected"]] == ["freeze", "kill", "resume"]
    # neither faulted vehicle touched the ground (docs/faults.md rows 1 and 2). The loss is counted from the
    # fault's instant, so it includes a descent the vehicle was in, the last setpoint's 0.4 m budget and the
    # gusts in PX4's Hold (the harness: up to 0.8 m; 0.92 m here once, for a vehicle sinking at 0.5 m/s)
    assert s["fault_touched_ground"] == [] and max(s["fault_height_loss_m"].values()) < 1.5, s["fault_height_loss_m"]
    sim = json.loads((folder / "sim" / "summary.json").read_text())
    assert [st["armed"] for st in sim["final_state"]] == [False, False, False, True]
    assert not (folder / "agent4.json").exists() and (folder / "agent2.json").exists()


@full
def test_a_live_insider_fuzzing_every_key_harms_nobody_and_a_reload_beside_it_resumes_within_seconds(tmp_path):
    """Faults 7 and 13 live, in one flight. A process holding vehicle 2's swarm certificate puts malformed and
    oversized messages on every key at 1 kHz for 10 s: the ACL drops what that certificate may not put; the rest
    reaches the daemons' decoders, which refuse and count it. Meanwhile SIGHUP to vehicle 3's daemon: it restarts its
    Zenoh session (TLS, ACL) with its [security] files read again, on a worker thread while its control loop goes on,
    every subscription and its liveliness token declared again; its peers' data arrives again within 5 s. Every
    daemon flies on, covers and lands (no violation, nobody left armed)."""
    f = _toml(tmp_path, '[[timeline]]\nafter_active_s = 1.0\nevent = "insider"\nvehicle = 2\nduration_s = 10.0\n'
                        'rate_hz = 1000.0\n\n[[timeline]]\nafter_active_s = 2.0\nevent = "session-restart"\n'
                        'vehicle = 3\n')
    r = _run(tmp_path, f, "--no-netns")
    (ins,) = r["insiders"]
    assert ins["credential"] == "vehicle 2" and ins["sent"] >= 8000 and ins["rate_hz"] >= 800, ins
    assert set(ins["by_stream"]) >= {"beacon", "emb", "status", "mission", "cmd", "truth"}, ins["by_stream"]
    assert sum(r["daemons_refused"].values()) > 0, r["daemons_refused"]  # vehicle 2's own keys reached them
    folder = tmp_path / "out" / "live" / "circle-D0-s2000"
    report = json.loads((folder / "agent3.json").read_text())
    texts = [e["text"] for e in report["events"] if e["kind"] == "reload"]
    assert texts and texts[0].startswith("Zenoh session restarted in"), texts
    again = [float(t.split()[2]) for t in texts if t.startswith("data again")]
    assert again and again[0] < 5.0, texts
    assert r["all_covered"] and set(r["phases_at_end"]) == {"landed"}, (r["end_reason"], r["phases_at_end"])
    for log in folder.glob("agent*.log"):
        assert "Traceback" not in log.read_text(), log


@full
def test_a_live_hang_is_ended_by_the_watchdog_and_the_restarted_daemon_only_observes(tmp_path):
    """Fault 12 live: vehicle 2's daemon stops (SIGSTOP) for good. The launcher's watchdog (the shipped systemd
    unit's: WatchdogSec 2 s, Restart=on-failure) aborts it and starts it again; PX4's Hold keeps the vehicle in
    the air meanwhile, and the new daemon finds it armed under PX4 and does not take it back; at the mission's end
    the launcher's land goes to PX4 (NAV_LAND). Nobody is left armed; no violation. (The circle is not covered:
    vehicle 2 holds where it hung.)"""
    f = _toml(tmp_path, '[[timeline]]\nafter_active_s = 1.0\nevent = "hang"\nvehicle = 2\n', time_limit_s=20)
    r = _run(tmp_path, f, "--no-netns")
    folder = tmp_path / "out" / "live" / "circle-D0-s2000"
    s = json.loads((folder / "summary.json").read_text())
    what = [(w["vehicle"], w["event"]) for w in s["watchdog"]]
    assert what == [(2, "watchdog"), (2, "died"), (2, "restart")], s["watchdog"]
    hung_at = next(e["t_s"] for e in r["faults_injected"] if e["event"] == "hang")
    fired = s["watchdog"][0]["t_s"]
    # WatchdogSec after the last ping, which came up to a ping interval (WatchdogSec / 4) before the hang
    assert 1.4 <= fired - hung_at <= 4.0, (hung_at, fired)
    assert s["restarts"] == {"2": 1}
    assert r["fault_touched_ground"] == [] and r["fault_height_loss_m"]["2"] < 1.5, r["fault_height_loss_m"]
    log = (folder / "agent2.log").read_text()
    assert "boot -> observe_only (vehicle already armed at link-up" in log, log[-3000:]
    assert s["agent_phases_at_end"]["2"] == "observe_only"  # it never took the vehicle back (PX4 landed it)
    assert r["armed_at_end"] == [], r["armed_at_end"]
