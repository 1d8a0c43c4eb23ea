"""Acceptance over real MAVLink/UDP in real time, realism on: `swarmd fly` processes against the simulator."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bench.flight_swarm import SwarmFlight, antipodal, fly_swarm
from flight.ladder import LadderConfig

pytestmark = pytest.mark.slow


def _check_ticks(ticks):
    """Every control slot is accounted for, and the loop kept time in most of them.

    How many ticks a real-time flight misses on a shared two-core host is the host's figure, not the
    daemon's: on 2026-12-21 this VM lost 22 % of its CPU time to steal, and two 100 Hz vehicles then
    missed 24 % of their ticks (12-17 % on other runs, 6-10 % for four vehicles; the old code the
    same). Those figures are `swarmd bench nmpc --swarm`'s; here a loop that stopped solving (nearly
    every slot missed) fails, and the flight's behaviour (safe, at its goal, landed) is the test."""
    assert ticks["slots"] == ticks["on_time"] + ticks["missed"] + ticks["idle"]
    assert ticks["missed"] == ticks["late"] + ticks["fallback"]  # a fault tick is served by the ladder
    assert ticks["faults"] == 0 and ticks["hook_errors"] == 0, ticks
    assert ticks["on_time"] > ticks["missed"], ticks


def _check_landed(result, i):
    """Vehicle i landed under its own control and disarmed.

    One exception, and it is the harness's: the simulator runs as a thread of the test process, and
    where that process stalled (late in a long suite: a garbage-collection pass, a host's steal) the
    telemetry stopped for longer than the ladder's ``stale_s``. PX4's Hold is then the daemon's right
    answer, and the vehicle must still end disarmed on the ground (PX4's Land at --land-after)."""
    v, sim = result["vehicles"][i], result["sim"]
    if v["phase"] == "landed":
        return
    stale = any("state estimate stale" in e["text"] for e in v["events"])
    assert stale and sim["max_wake_gap_s"] > LadderConfig.stale_s, (v["phase"], sim["max_wake_gap_s"], v["events"])
    final = sim["final_state"][i]
    assert not final["armed"] and final["landed"], final


def _check_swarm(result, n, *, within_s=20.0):
    sep = result["sim"]["separation"]
    assert sep["violation_steps"] == 0 and sep["min_distance_m"] >= 0.5, sep  # every physics step
    assert result["returncodes"] == [0] * n
    for i, v in enumerate(result["vehicles"]):
        _check_landed(result, i)
        assert v["reached_s"] is not None and v["reached_s"] <= within_s, v["reached_s"]
        _check_ticks(v["ticks"])
    # PX4's allocator keeps torque authority: the applied input leaves motor headroom (docs/flight.md#saturation)
    assert max(result["sim"]["motor_saturation_fraction"]) <= 0.01, result["sim"]["motor_saturation_fraction"]


def test_one_vehicle_hovers_steps_and_lands_over_udp(ports, tmp_path):
    fl = SwarmFlight(spawn_ne_m=((0.0, 0.0),), goals_ne_m=((4.0, 0.0),), hold_s=10.0, profile_ticks=True)
    r = fly_swarm(fl, ports, tmp_path)
    v = r["vehicles"][0]
    assert r["returncodes"] == [0]
    _check_landed(r, 0)
    assert v["reached_s"] <= 4.0  # a 4 m step to within c = 0.2 m
    goal = np.array(v["goal_ned_m"])
    t, pos = r["truth_t"], r["truth_pos"][:, 0]
    reach_t = t[np.argmax(np.linalg.norm(pos - goal, axis=1) <= 0.2)]
    after = (t > reach_t) & (t < reach_t + 9.0)
    assert (pos[after, 0] - goal[0]).max() <= 0.1  # overshoot
    hover = np.linalg.norm(pos[(t > reach_t + 1.0) & (t < reach_t + 9.0)] - goal, axis=1)
    assert np.percentile(hover, 95) <= 0.10  # "2 sigma": 95 % of ground-truth samples within 10 cm
    assert max(r["sim"]["motor_saturation_fraction"]) <= 0.01
    _check_ticks(v["ticks"])
    # --profile-ticks (swarmd bench tick's source): one row per flying tick, and every tick solves its NMPC
    prof = v["tick_profile"]
    assert prof["ticks"] >= v["ticks"]["on_time"] and prof["ticks"] <= v["ticks"]["on_time"] + v["ticks"]["missed"]
    st = prof["stages"]
    assert st["nmpc"]["median_us"] > 50.0 and st["mavlink_in"]["median_us"] > 0.0, st
    assert prof["all_in"]["median_us"] >= sum(s["median_us"] for s in st.values()) * 0.5  # the parts in the whole


@pytest.mark.parametrize("n", [2, 4])
def test_antipodal_swap_with_ecbf_keeps_half_a_metre(n, ports, tmp_path):
    r = fly_swarm(antipodal(n), ports, tmp_path)
    _check_swarm(r, n)


def test_ten_drone_antipodal_swap_on_two_cores(tmp_path):
    # ten NMPC processes at 100 Hz do not fit two cores (docs/flight.md#numbers); 50 Hz with 10 nodes
    # fitted in one run with the direct QP path, 25 Hz leaves half the machine free, so a loaded CI
    # host still flies it; the ECBF design pays for the longer setpoint hold (gentler gains)
    fl = dataclasses.replace(antipodal(10), rate_hz=25.0, nodes=10)
    base = 45000 + (os.getpid() % 100) * 60  # ten vehicles need wider port blocks than the fixture's
    r = fly_swarm(fl, {"bind_base_port": base, "send_base_port": base + 20, "feed.base_port": base + 40}, tmp_path)
    sep = r["sim"]["separation"]
    assert sep["violation_steps"] == 0 and sep["min_distance_m"] >= 0.5, sep  # safety is never traded
    assert r["returncodes"] == [0] * 10
    for i in range(10):
        _check_landed(r, i)
    assert max(r["sim"]["motor_saturation_fraction"]) <= 0.01, r["sim"]["motor_saturation_fraction"]
    # a vehicle whose overruns persist (a loaded CI host) must walk the ladder to a controlled
    # landing rather than fly on; at this rate nearly all reach their goals
    reached = [v for v in r["vehicles"] if v["reached_s"] is not None and v["reached_s"] <= 20.0]
    assert len(reached) >= 9, [v["reached_s"] for v in r["vehicles"]]
    for v in r["vehicles"]:
        if v["reached_s"] is None:
            assert any("braking -> landing" in e["text"] for e in v["events"]), v["events"][-5:]
        _check_ticks(v["ticks"])


def test_fly_rejects_bad_arguments_without_a_traceback():
    for args in (["--connect", "tcp://x:1"], ["--goto", "1,a"], ["--alt", "500"], ["--fence", "1,1,0,0"],
                 ["--set-px4-params", "COM_OBL_RC_ACT"], ["--set-px4-params", "COM_OF_LOSS_T=nan"]):
        p = subprocess.run([sys.executable, "-m", "flight.cli", *args], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, args
        assert "error:" in p.stderr and "Traceback" not in p.stderr


def test_fly_refuses_an_unsafe_vehicle(sim_factory, tmp_path):
    """The simulator starts with PX4's defaults (COM_OBL_RC_ACT 0, COM_OF_LOSS_T 1 s): without
    --set-px4-params, fly refuses with both reasons and never arms."""
    sim = sim_factory(vehicles=1)
    out = tmp_path / "s.json"
    p = subprocess.run([sys.executable, "-m", "flight.cli", "--connect",
                        f"udpin://127.0.0.1:{sim.server.cfg.send_base_port}", "--summary", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 3 and "COM_OBL_RC_ACT = 0" in p.stderr and "COM_OF_LOSS_T = 1 s" in p.stderr
    assert json.loads(out.read_text())["phase"] == "preflight_failed"
    assert not sim.world.commanders[0].armed


def test_fly_over_a_signed_link_lands_on_sighup(sim_factory, tmp_path):
    """`swarmd fly --mavlink-key` against a vehicle that holds that key (docs/flight.md#signing): it arms and
    climbs with every frame signed both ways; a SIGHUP (the terminal gone) lands it and the process exits 0 with
    the vehicle disarmed, instead of dying mid-air."""
    from flight.mavlink_io import write_signing_key

    key = write_signing_key(tmp_path / "mavlink.key")
    sim = sim_factory(vehicles=1, mavlink_signing_key_hex=key)
    out = tmp_path / "s.json"
    p = subprocess.Popen([sys.executable, "-m", "flight.cli", "--connect",
                          f"udpin://127.0.0.1:{sim.server.cfg.send_base_port}", "--set-px4-params", "swarm",
                          "--mavlink-key", str(tmp_path / "mavlink.key"), "--alt", "1.5", "--summary", str(out),
                          "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and -sim.world.truth.pos_ned_m[0][2] < 1.2:
            time.sleep(0.2)
        assert -sim.world.truth.pos_ned_m[0][2] >= 1.2, "never climbed"
        p.send_signal(signal.SIGHUP)
        text, _ = p.communicate(timeout=90)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, text[-2000:]
    s = json.loads(out.read_text())
    assert s["phase"] == "landed" and s["armed_at_exit"] is False and s["link_signed"], s["phase"]
    assert not any(s["link_signing_refused"].values()), s["link_signing_refused"]
    assert not sim.world.commanders[0].armed
    assert not [k for k in sim.world.bad_input_counts() if k.startswith("signing_")]  # every frame signed
