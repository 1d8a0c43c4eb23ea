"""``swarmd launch`` (swarm/launch.py): simulated swarms of real daemons on one or two hosts, end to end."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agent.rounds import MISS_CAUSES
from transport import keys
from transport.backend import SessionConfig, open_backend
from transport.wire import Status, decode

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def _free_base() -> int:
    return 20000 + (os.getpid() % 97) * 200


@pytest.mark.slow
def test_launch_four_agents_fly_a_circle_mission_end_to_end(tmp_path):
    """The main job, secured by default, with the delay study's impairment on (0.15 s on each embedding: the
    callback bridge must not bypass it, so it shows as >= 150 ms per layer) and the swarm still covering."""
    from mcap.reader import make_reader

    from swarm.launch import LaunchConfig, run_launch

    s = run_launch(LaunchConfig(agents=4, task="circle", time_limit_s=40, base_port=_free_base(), emb_delay_s=0.15,
                                layer_deadline_s=0.25), tmp_path, progress=open(os.devnull, "w"))
    assert s["violation_steps"] == 0 and s["min_separation_m"] >= 0.5, s  # ground truth, every physics step
    assert s["physics_steps"] > 5000
    # secured by default: the daemons trusted only this run's operator key, which signed the mission and lands
    assert s["security"].startswith("missions and commands signed by a throwaway operator key")
    # and Zenoh over mutual TLS with a throwaway CA, the ACL on every peer (docs/security.md#transport)
    assert "Zenoh over mutual TLS" in s["security"] and s["listen"].startswith("tls/"), s["security"]
    assert "Zenoh over mutual TLS" in (tmp_path / "agent1.log").read_text()
    # and every MAVLink frame signed, both ways, with a throwaway key (docs/flight.md#signing)
    assert "MAVLink 2 signed both ways" in s["security"], s["security"]
    r1 = json.loads((tmp_path / "agent1.json").read_text())
    assert r1["secured"] and r1["mission"] == s["mission"]["id"]
    assert r1["link_signed"] and not any(r1["link_signing_refused"].values()), r1["link_signing_refused"]
    sim_bad = json.loads((tmp_path / "sim" / "summary.json").read_text())["bad_input"]
    assert not [k for k in sim_bad if k.startswith("signing_")], sim_bad  # the vehicles refused no frame
    assert any(e["text"] == "land from launch-1" for e in r1["events"])
    assert s["all_covered"] and s["coverage_time_s"] is not None and s["uncovered_at_end"] == [], \
        {k: s[k] for k in ("end_reason", "uncovered_at_end", "mission_active_s", "wall_s")}
    assert s["clean_shutdown"] and set(s["agent_phases_at_end"].values()) == {"landed"}
    # a control loop that stopped keeping time fails here; the missed-tick figure itself depends on the
    # host (this 2-core VM lost 22 % of its CPU to steal on 2026-12-21) and is the benchmarks' business
    assert s["missed_ticks_pct_max"] < 25.0
    # the GATP rounds' Table I, as the daemons measured it
    assert s["planner"].startswith("GATP") and s["planner_rounds_median"] > 0
    assert 0 < s["planner_inference_ms_median"] < 100
    assert 150 <= s["planner_comm_delay_ms_median"] < 250, s["planner_comm_delay_ms_median"]
    assert 0 < s["planner_layers_full_fraction_min"] <= 1.0
    # every layer missed is explained: the causes' keys, counts summed over the daemons
    assert set(s["planner_layer_misses"]) == set(MISS_CAUSES)
    assert all(isinstance(n, int) and n >= 0 for n in s["planner_layer_misses"].values())
    for f in ("summary.json", "trajectories.png", "run.mcap", "sim/summary.json", "agent1.log"):
        assert (tmp_path / f).stat().st_size > 0, f
    with open(tmp_path / "run.mcap", "rb") as fh:
        topics = {ch.topic for ch in make_reader(fh).get_summary().channels.values()}
    assert {"/vehicle1/pose", "/vehicle4/pose", "/agent1/events"} <= topics


def test_the_qp_interface_reaches_every_daemons_toml_and_a_bad_one_is_refused():
    from swarm.launch import LaunchConfig, agent_tree

    assert agent_tree(LaunchConfig(agents=3, qp_interface="casadi"), 1, 0)["control"] == {"qp_interface": "casadi"}
    with pytest.raises(ValueError, match="qp-interface"):
        LaunchConfig(qp_interface="fast")


def test_tick_profiling_reaches_every_daemons_control_and_a_rate_the_daemons_refuse_is_refused_here():
    """swarmd bench tick's switch; and --rate-hz 5 once started ten daemons that each exited on their config."""
    from swarm.launch import LaunchConfig, agent_tree

    assert agent_tree(LaunchConfig(agents=3, profile_ticks=True), 1, 0)["control"] == {"profile_ticks": True}
    assert "control" not in agent_tree(LaunchConfig(agents=3), 1, 0)
    for bad in (5.0, 1000.0):
        with pytest.raises(ValueError, match=r"--rate-hz must be in \[20, 250\]"):
            LaunchConfig(rate_hz=bad)


def test_a_swarm_its_field_cannot_hold_at_its_barrier_radius_is_refused_in_one_line():
    """50 agents on the px4-sih estimator need spawn points 2.84 m apart, more than random placement fits in the
    18 x 18 m field. The search used to run for good (the launch hung before its first line of output)."""
    from swarm.launch import LaunchConfig, spawn_layout

    assert len(spawn_layout(LaunchConfig(agents=50))) == 50  # motion capture's radius: room for 50
    assert len(spawn_layout(LaunchConfig(agents=30, estimator="px4-sih"))) == 30
    with pytest.raises(ValueError, match=r"no room for 50 spawn points 2\.84 m apart .*fly fewer agents"):
        LaunchConfig(agents=50, estimator="px4-sih")


@pytest.mark.slow
def test_clock_offsets_are_measured_and_a_large_one_blocks_takeoff(tmp_path):
    from swarm.launch import LaunchConfig, run_launch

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


@pytest.mark.slow
def test_ctrl_c_lands_every_vehicle_then_stops_daemons_and_simulator_without_orphans(tmp_path):
    base = _free_base() + 100
    p = subprocess.Popen([sys.executable, "-m", "agent.cli", "launch", "--agents", "3", "--task", "zone",
                          "--time-limit", "60", "--base-port", str(base), "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV, start_new_session=True)
    # the run is on TLS with its throwaway CA: this observer joins with the run's operator certificate (a
    # plain TCP observer is not let in: tests/transport/test_pki.py)
    from transport.pki import TlsFiles, session_security

    pki = tmp_path / "pki"
    files = TlsFiles(str(pki / "ca.pem"), str(pki / "operator-launch-1.pem"), str(pki / "operator-launch-1.key"))
    end = time.monotonic() + 60
    while time.monotonic() < end and not (pki / "sim.key").exists():
        time.sleep(0.2)
    tls, acl = session_security(files, "launch", "operator")
    bus = open_backend(SessionConfig(connect=(f"tls/127.0.0.1:{base + 150}",), lease_ms=1000, tls=tls, acl_json=acl))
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


def _two_hosts(tmp_path, offset_s: float, base: int, layout=None) -> tuple[dict, dict]:
    """Hosts A (vehicles 1-2) and B (3-4, joining A): on one loopback, or with ``layout`` in two network
    namespaces on a bridge, each with its own stack and address (the field's case)."""
    from transport.pki import init_ca

    # the two hosts share the swarm's CA (docs/security.md#transport), so they join over TLS
    init_ca(tmp_path / "ca", "launch")
    common = [sys.executable, "-m", "agent.cli", "launch", "--agents", "4", "--task", "circle", "--time-limit", "40",
              "--pki", str(tmp_path / "ca")]
    ns_a, ns_b, addr_a, addr_b = [], [], "127.0.0.1", "127.0.0.1"
    if layout is not None:
        va, vb = layout.vehicles
        ns_a, ns_b, addr_a, addr_b = layout.exec_prefix(va), layout.exec_prefix(vb), layout.addr(va), layout.addr(vb)
    a = subprocess.Popen([*ns_a, *common, "--host-vehicles", "1-2", "--base-port", str(base), "--listen-addr", addr_a,
                          "--out", str(tmp_path / "a")],
                         stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=ENV, start_new_session=True)
    b = subprocess.Popen([*ns_b, *common, "--host-vehicles", "3-4", "--base-port", str(base + 200), "--listen-addr",
                          addr_b, "--peer", f"tls/{addr_a}:{base + 150}", "--clock-offset", str(offset_s),
                          "--out", str(tmp_path / "b")],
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
    """docs/deploy.md: the two-host recipe across two network stacks (namespaces on a bridge: nothing is shared
    but the network), then a 50 ms clock offset refused (on loopback)."""
    from swarm import netns

    base = _free_base() + 2000
    layout = netns.create([153, 154])
    try:
        sa, sb = _two_hosts(tmp_path / "ten", 0.010, base, layout)
    finally:
        netns.destroy(layout)
    # across two network stacks over TLS with the shared CA (docs/security.md#transport)
    assert sb["listen"] == f"tls/{layout.addr(154)}:{base + 350}" and sb["peers"] == {
        f"tls/{layout.addr(153)}:{base + 150}": "reachable"}
    assert all("Zenoh over mutual TLS with the swarm's CA" in s["security"] for s in (sa, sb)), sb["security"]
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


def test_launch_with_the_px4_estimator_widens_the_mission_and_spawn_spacing():
    """The px4-sih estimator's budget widens the barrier (d_eff 2.64 m): the launcher's circle and spawn layout
    keep goals d_eff + 2c apart and vehicles clear of each other's barrier; no realism with it is refused."""
    import numpy as np
    import pytest

    from swarm.launch import LaunchConfig, d_eff_m, plan_mission, spawn_points

    cfg = LaunchConfig(agents=10, task="circle", estimator="px4-sih")
    g = plan_mission(cfg).stages[0].goals_ne_m
    d = np.linalg.norm(g[:, None] - g[None], axis=-1) + np.eye(10) * 1e9
    assert d_eff_m(cfg) == pytest.approx(2.64) and d.min() >= d_eff_m(cfg) + 0.4 - 1e-9
    assert np.linalg.norm(g[0] - g.mean(axis=0)) > 4.0  # a wider circle than the default 4 m
    s = spawn_points(10, 0, min_m=d_eff_m(cfg) + 0.2)
    ds = np.linalg.norm(s[:, None] - s[None], axis=-1) + np.eye(10) * 1e9
    assert ds.min() >= d_eff_m(cfg)
    with pytest.raises(ValueError, match="needs the realism profile"):
        LaunchConfig(agents=2, estimator="px4-sih", realism=False)


def test_launch_task_parameters_reach_the_mission_every_daemon_is_sent():
    """swarmd launch --param KEY=VALUE: the task registry's parameters, as for swarmd mission."""
    import numpy as np

    from swarm.launch import LaunchConfig, plan_mission

    g = plan_mission(LaunchConfig(agents=6, task_params=("radius_m=6", "center_ne_m=[8, 9]"))).stages[0].goals_ne_m
    assert np.allclose(np.linalg.norm(g - [8.0, 9.0], axis=1), 6.0)
    z = plan_mission(LaunchConfig(agents=4, task="zone", task_params=("rect_ne_m=[0, 0, 6, 6]",))).stages[0]
    assert z.goals_ne_m.min() >= 0.0 and z.goals_ne_m.max() <= 6.0


def test_the_terminal_rule_reaches_every_daemons_planner_and_bad_radii_are_refused():
    from agent.config import load_agent_config
    from swarm.launch import LaunchConfig, agent_tree

    tree = agent_tree(LaunchConfig(agents=3, terminal_radius_m=1.5), 2, 1)
    assert tree["planner"]["terminal_radius_m"] == 1.5
    assert load_agent_config(None, **{"planner.terminal_radius_m": 1.5}).planner.terminal_radius_m == 1.5
    with pytest.raises(ValueError, match="--terminal-radius must be in"):
        LaunchConfig(agents=3, terminal_radius_m=-1.0)


@pytest.mark.parametrize("kw, message", [
    (dict(listen_addr="nope"), "--listen-addr 'nope': expected an IP address"),
    (dict(join_timeout_s=0.1), "--join-timeout must be in"),
    (dict(partition=(1.0, 2.0, 3.0)), "--partition takes a vehicle's network link down: it needs --netns"),
    (dict(netns=True, peers=("tcp/10.0.0.1:7447",)), "--netns runs the whole swarm on this host's bridge"),
    (dict(netns=True, partition=(9.0, 2.0, 3.0)), "--partition VEHICLE:AFTER_S:DURATION_S"),
])
def test_multi_host_settings_are_validated(kw, message):
    from swarm.launch import LaunchConfig

    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        LaunchConfig(agents=4, **kw)


def test_bad_partition_and_an_address_this_host_lacks_are_one_line_errors(tmp_path):
    for args, text in ((["--partition", "2:x"], "--partition '2:x': expected VEHICLE:AFTER_S:DURATION_S"),
                       (["--param", "radius=3"], "swarmd launch: --param radius: not a parameter of task 'circle' "
                                                 "(its parameters: center_ne_m, radius_m)"),
                       (["--task", "zone", "--param", "rect_ne_m=[0, 0, 9]"],
                        "swarmd launch: zone.rect_ne_m: expected 4 numbers, got [0, 0, 9]"),
                       (["--listen-addr", "10.9.9.9", "--base-port", str(_free_base() + 60)],
                        "cannot open a Zenoh session")):
        p = subprocess.run([sys.executable, "-m", "agent.cli", "launch", "--agents", "2", "--out", str(tmp_path),
                            *args], capture_output=True, text=True, timeout=120, env=ENV)
        assert p.returncode == 2 and text in p.stderr and "Traceback" not in p.stderr, p.stderr
