"""``swarmd launch``: the one-laptop swarm — the built-in simulator plus N ``swarmd agent`` processes.

Each daemon runs in its own process session with its own Zenoh endpoint on ``--listen-addr``
(loopback by default; with ``--netns`` each daemon in its own network namespace on a bridge),
joined through the launcher's endpoint; the launcher publishes the mission (the daemons
re-publish it, so a late joiner gets it), shows live progress from ground truth and the
daemons' status, and at the end commands a landing, stops the daemons, then the simulator,
and writes the run folder: ``summary.json``, ``trajectories.png``, ``run.mcap`` (Foxglove),
the simulator's logs and every daemon's log and report. Ctrl-C lands everyone first.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from agent.config import JOIN_TIMEOUT_S, ImpairSection
from agent.mission import (
    COVERAGE_M,
    SEQUENCE,
    TASKS,
    MissionError,
    MissionPlan,
    parse_task_params,
    plan_from_task,
    task_help,
)
from agent.rounds import DEFAULT_DEADLINE_S, MISS_CAUSES
from agent.terminal import DEFAULT_RADIUS_M as DEFAULT_TERMINAL_RADIUS_M
from flight import DEFAULT_QP_INTERFACE, QP_INTERFACES, check_rate_hz
from flight.link import OFFBOARD_LOSS_MAX_S
from flight.neighbours import FeedError, decode_truth_feed
from flight.safety import ESTIMATE_P99_M, SafetyConfig, design
from sim.config import load_sim_config
from swarm.monitor import MissionMonitor


@dataclass(frozen=True)
class LaunchConfig:
    agents: int = 10
    task: str = "circle"
    goals_file: str = ""
    task_params: tuple[str, ...] = ()  # KEY=VALUE, the task's registered parameters (swarmd launch --param)
    seed: int = 0
    rate_hz: float = 20.0  # 10 daemons on 2 cores: docs/agent.md#numbers
    nodes: int = 10
    planner: str = "auto"  # gatp when a bundle is available, else hungarian (said so)
    bundle: str = ""
    time_limit_s: float = 60.0
    altitude_m: float = 2.0
    realism: bool = True
    swarm: str = "launch"
    base_port: int = 15000  # MAVLink, feed and Zenoh ports are allocated from here
    emb_delay_s: float = 0.0  # the delay study: one-way delay on embeddings
    # more receive-side impairment in every daemon (swarmd stress --live: the scenario's network section)
    impair: ImpairSection = field(default_factory=ImpairSection)
    layer_deadline_s: float = DEFAULT_DEADLINE_S
    planner_wake: str = "arrival"  # planner.wake of every daemon (docs/transport.md)
    terminal_radius_m: float = DEFAULT_TERMINAL_RADIUS_M  # planner.terminal_radius_m of every daemon (0: off)
    qp_interface: str = DEFAULT_QP_INTERFACE  # control.qp_interface of every daemon (docs/flight.md#solver)
    # the simulator's estimator-error profile and the daemons' barrier budget for it (docs/flight.md#estimation)
    estimator: str = "mocap"
    clock_offset_s: tuple[float, ...] = ()  # per agent (tests of the clock check)
    host_vehicles: tuple[int, int] = (0, 0)  # (first, last) vehicle ids this host runs; (0, 0): all
    peers: tuple[str, ...] = ()  # other launch hosts' Zenoh endpoints to join
    host_clock_offset_s: float = 0.0  # added to every local daemon's swarm clock (multi-host clock tests)
    listen_addr: str = "127.0.0.1"  # this host's launcher and daemons listen (Zenoh) on it: one the others reach
    join_timeout_s: float = JOIN_TIMEOUT_S  # from the first take-off: one never heard by then lands the swarm
    netns: bool = False  # every daemon in its own network namespace on a bridge (root, Linux)
    partition: tuple[float, float, float] = ()  # (vehicle id, after the mission is active s, for s): --netns
    insecure: bool = False  # plain Zenoh and unsigned missions and commands (by default: TLS and signatures)
    # a folder with the swarm's CA (swarmd keys init): hosts of one multi-host swarm share it; "": one host makes
    # a throwaway CA in its run folder (with --peer and no CA, the transport is plain TCP: said in the summary)
    pki: str = ""
    # the live Foxglove view (docs/viewing.md): "" off, else HOST:PORT to serve it on (loopback unless said)
    foxglove: str = ""
    # supervise the daemons as deploy/systemd/swarmd@.service does on a drone (WatchdogSec, Restart=on-failure):
    # 0 off, else the watchdog in s (swarm/supervisor.py, docs/faults.md scenario 12)
    watchdog_s: float = 0.0
    profile_ticks: bool = False  # control.profile_ticks of every daemon (swarmd bench tick)

    def __post_init__(self) -> None:
        if self.watchdog_s:
            from swarm.supervisor import WatchdogConfig

            WatchdogConfig(watchdog_s=self.watchdog_s)
        if self.foxglove:
            from agent.view import parse_bind

            parse_bind(self.foxglove)  # one line naming the bad address
        if not 1 <= self.agents <= 50:
            raise ValueError("--agents must be in [1, 50]")
        check_rate_hz(self.rate_hz, "--rate-hz")
        if self.task not in (*TASKS, SEQUENCE):
            raise ValueError(f"--task must be one of {', '.join((*TASKS, SEQUENCE))}")
        if self.planner not in ("auto", "gatp", "hungarian"):
            raise ValueError("--planner must be auto, gatp or hungarian")
        if self.planner_wake not in ("arrival", "tick"):
            raise ValueError("--planner-wake must be arrival or tick")
        if not 0.0 <= self.terminal_radius_m <= 20.0:
            raise ValueError("--terminal-radius must be in [0, 20] m (0: off)")
        if self.estimator not in ESTIMATE_P99_M:
            raise ValueError(f"--estimator must be one of {', '.join(sorted(ESTIMATE_P99_M))}")
        if self.estimator != "mocap" and not self.realism:
            raise ValueError("--estimator needs the realism profile (drop --no-realism)")
        if self.qp_interface not in QP_INTERFACES:
            raise ValueError(f"--qp-interface must be one of {', '.join(QP_INTERFACES)}")
        if not 0 <= self.emb_delay_s <= 5 or not 0 < self.layer_deadline_s <= 10:
            raise ValueError("--emb-delay must be in [0, 5] s and the layer deadline in (0, 10] s")
        if not 1024 <= self.base_port <= 65535 - 200:
            raise ValueError("--base-port must leave 200 ports below 65535")
        if not 5 <= self.time_limit_s <= 3600:
            raise ValueError("--time-limit must be in [5, 3600] s")
        a, b = self.host_vehicles
        if (a, b) != (0, 0) and not 1 <= a <= b <= self.agents:
            raise ValueError(f"--host-vehicles must be FIRST-LAST within 1..{self.agents}")
        try:
            ipaddress.ip_address(self.listen_addr)
        except ValueError:
            raise ValueError(f"--listen-addr {self.listen_addr!r}: expected an IP address of this host, e.g. "
                             "192.168.1.10") from None
        if not 1.0 <= self.join_timeout_s <= 600.0:
            raise ValueError("--join-timeout must be in [1, 600] s")
        if self.netns and (self.peers or (a, b) != (0, 0) or self.listen_addr != "127.0.0.1"):
            raise ValueError("--netns runs the whole swarm on this host's bridge: drop --peer, --host-vehicles "
                             "and --listen-addr")
        spawn_layout(self)  # a field too small for the swarm at its barrier radius: one line, not a hang
        if self.partition:
            vid, after, dur = self.partition
            if not self.netns:
                raise ValueError("--partition takes a vehicle's network link down: it needs --netns")
            if vid != int(vid) or not 1 <= vid <= self.agents or not after >= 0 or not 0 < dur <= 600:
                raise ValueError(f"--partition VEHICLE:AFTER_S:DURATION_S: a vehicle in 1..{self.agents}, "
                                 "AFTER_S >= 0, DURATION_S in (0, 600]")

    @property
    def local(self) -> list[int]:
        """0-based indices of the vehicles this host simulates and flies."""
        a, b = self.host_vehicles
        return list(range(self.agents)) if (a, b) == (0, 0) else list(range(a - 1, b))


def spawn_ne_to_ned(spawn: np.ndarray) -> np.ndarray:
    return np.column_stack([spawn, np.zeros(len(spawn))])


SPAWN_TRIES = 20000  # random candidates before the field counts as full (10 points at 2.8 m take ~30)


def spawn_points(n: int, seed: int, area=(1.0, 1.0, 19.0, 19.0), min_m: float = 1.6) -> np.ndarray:
    """Seeded random spawn points in the area (north-east corners), at least ``min_m`` apart. Raises ValueError
    when ``SPAWN_TRIES`` candidates do not place them all: random placement fills at most about half the field
    with such discs, and an unbounded search hung for good (50 agents at the px4-sih radius)."""
    rng = np.random.default_rng([seed, 7])
    pts: list[np.ndarray] = []
    for _ in range(SPAWN_TRIES):
        if len(pts) == n:
            break
        p = rng.uniform(area[:2], area[2:])
        if all(np.linalg.norm(p - q) >= min_m for q in pts):
            pts.append(p)
    if len(pts) < n:
        raise ValueError(f"no room for {n} spawn points {min_m:.2f} m apart in the {area[2] - area[0]:g} x "
                         f"{area[3] - area[1]:g} m field (placed {len(pts)}): fly fewer agents, or a more accurate "
                         "estimator (its barrier radius sets the spacing)")
    return np.array(pts)


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the launcher dies, however it dies (Linux), so a
    killed launcher leaves no daemon flying on: SIGTERM lands it, then it exits."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    os.setsid()  # its own process session, as if start_new_session=True


class _Supervisor:
    """The adapter of swarm/supervisor.py: a notify socket per daemon, signals, restarts."""

    def __init__(self, cfg: LaunchConfig, vids: list[int], t0: float) -> None:
        import socket
        import tempfile

        from swarm.supervisor import Watchdog, WatchdogConfig

        self.wd = Watchdog(WatchdogConfig(watchdog_s=cfg.watchdog_s), vids, 0.0)
        self.t0 = t0
        # a short path (AF_UNIX allows 107 bytes), a file not an abstract name: it crosses network namespaces
        self.dir = Path(tempfile.mkdtemp(prefix="swarmd-notify-"))
        self.socks: dict[int, socket.socket] = {}
        for v in vids:
            so = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            so.bind(str(self.dir / f"{v}.sock"))
            so.setblocking(False)
            self.socks[v] = so
        self.watchdog_usec = int(cfg.watchdog_s * 1e6)

    def env(self, vid: int) -> dict:
        return {"NOTIFY_SOCKET": str(self.dir / f"{vid}.sock"), "WATCHDOG_USEC": str(self.watchdog_usec)}

    def step(self, now: float, agents: _Agents, control, starts: dict, local: list[int], out_dir: Path) -> None:
        t = now - self.t0
        for v, so in self.socks.items():
            while True:
                try:
                    self.wd.message(v, so.recv(4096).decode(errors="replace"), t)
                except BlockingIOError:
                    break
        procs = {i + 1: p for i, p in zip(local, agents.procs)}
        for v, what in self.wd.step(t, {v: p.poll() for v, p in procs.items()}):
            p = procs[v]
            if what == "abort":
                for sig in (signal.SIGABRT, signal.SIGCONT):  # systemd follows a kill signal with SIGCONT
                    try:
                        os.kill(p.pid, sig)
                    except ProcessLookupError:
                        pass
            elif what == "kill":
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            else:
                args, env = starts[v]
                log = open(out_dir / f"agent{v}.log", "a")
                new = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env,
                                       preexec_fn=_die_with_parent)
                agents.procs[local.index(v - 1)] = new
                if control is not None:
                    control.replace(v, new)

    def close(self) -> None:
        import shutil

        for so in self.socks.values():
            so.close()
        shutil.rmtree(self.dir, ignore_errors=True)


class _Agents:
    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def signal_all(self, sig) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass

    def wait(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if all(p.poll() is not None for p in self.procs):
                return True
            time.sleep(0.1)
        return False


def resolve_planner(cfg: LaunchConfig) -> tuple[str, str, str]:
    from agent.gatp import shipped_bundle

    bundle = cfg.bundle or (str(shipped_bundle()) if shipped_bundle() else "")
    if cfg.planner == "gatp" and not bundle:
        raise ValueError("--planner gatp needs --bundle: no trained GATP bundle is shipped yet (docs/planner.md)")
    if cfg.planner == "auto":
        if bundle:
            return "gatp", bundle, "GATP bundle " + bundle
        return "hungarian", "", "hungarian assignment baseline (no trained GATP bundle is shipped yet)"
    return cfg.planner, bundle, cfg.planner


def endpoint(addr: str, port: int, tls: bool = False) -> str:
    """A Zenoh TCP (or TLS) locator (IPv6 addresses in brackets)."""
    scheme = "tls" if tls else "tcp"
    return f"{scheme}/[{addr}]:{port}" if ":" in addr else f"{scheme}/{addr}:{port}"


class LaunchControl:
    """What a fault timeline may do to a running launch (``swarmd stress --live``): signal a vehicle's daemon,
    cut the network between two parties of the --netns bridge. ``None`` for a party is the root namespace:
    the simulator (MAVLink) and the launcher (Zenoh)."""

    def __init__(self, procs: dict[int, subprocess.Popen], layout, *, out_dir: Path | None = None,
                 swarm: str = "", endpoints=(), tls: dict | None = None, agents: int = 0) -> None:
        self._procs, self.layout = procs, layout
        # for an insider: the launcher's and every local daemon's Zenoh endpoint (a peer does not relay for others)
        self._out_dir, self._swarm, self._endpoints, self._tls, self._agents = out_dir, swarm, endpoints, tls, agents
        self._insiders: list[tuple[subprocess.Popen, Path]] = []

    def insider(self, vid: int, duration_s: float, rate_hz: float, seed: int) -> None:
        """Start stress/insider.py with vehicle ``vid``'s certificate (None with --insecure: a plain process),
        connected to the launcher's endpoint."""
        k = len(self._insiders)
        out = self._out_dir / f"insider{k}.json"
        args = [sys.executable, "-m", "stress.insider", "--swarm", self._swarm,
                *[x for ep in self._endpoints for x in ("--connect", ep)], "--vehicle", str(vid), "--agents",
                str(self._agents), "--rate", str(rate_hz), "--duration", str(duration_s), "--seed", str(seed),
                "--out", str(out)]
        if self._tls is not None:
            f = self._tls[f"vehicle-{vid}"]
            args += ["--tls", f.ca_cert, f.cert, f.key]
        log = open(self._out_dir / f"insider{k}.log", "w")
        self._insiders.append((subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                                preexec_fn=_die_with_parent), out))

    def stop_insiders(self) -> list[dict]:
        """Wait for each insider to finish its run (stopping one still going), and return their reports."""
        import json

        reports = []
        for proc, out in self._insiders:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            reports.append(json.loads(out.read_text()) if out.exists() else {"error": f"no report ({proc.returncode})"})
        self._insiders.clear()
        return reports

    def replace(self, vid: int, proc: subprocess.Popen) -> None:
        """Vehicle ``vid``'s daemon was started again (the supervisor)."""
        self._procs[vid] = proc

    def signal(self, vid: int, sig: int) -> bool:
        """False when the daemon is gone already."""
        proc = self._procs[vid]
        if proc.poll() is not None:
            return False
        proc.send_signal(sig)
        return True

    def cut(self, a: int | None, b: int | None, cut: bool) -> None:
        from swarm import netns

        if self.layout is None:
            raise RuntimeError("cutting a link needs --netns")
        addr = lambda v: self.layout.bridge_addr if v is None else self.layout.addr(v)  # noqa: E731
        netns.cut_route(self.layout, a, addr(b), cut)
        netns.cut_route(self.layout, b, addr(a), cut)


def run_launch(cfg: LaunchConfig, out_dir: Path, *, progress=sys.stdout, stop_flag=None, faults=None) -> dict:
    """Fly the run; with --netns the namespaces are built first and removed on every way out.

    ``faults``: a fault timeline (``stress.live.LiveTimeline``): ``step(t_s, monitor, control)`` each loop,
    ``release(control)`` before the daemons are stopped, ``report()`` merged into the summary."""
    if not cfg.netns:
        return _fly(cfg, out_dir, None, progress, stop_flag, faults)
    from swarm import netns

    layout = netns.create([i + 1 for i in cfg.local])
    try:
        return _fly(cfg, out_dir, layout, progress, stop_flag, faults)
    finally:
        netns.destroy(layout)


@dataclass(frozen=True)
class _Addresses:
    """Where each party of this host listens: the launcher (and the simulator's truth feed) on ``addr``; each
    daemon's Zenoh on ``daemon[vid]`` and its MAVLink on ``mav[vid]``. Loopback, the --listen-addr, or with
    --netns each daemon's namespace address on the bridge (MAVLink and Zenoh both cross it)."""

    addr: str
    daemon: dict[int, str]
    mav: dict[int, str]
    zenoh_port: int
    tls: bool

    def launcher(self) -> str:
        return endpoint(self.addr, self.zenoh_port, self.tls)

    def of(self, vid: int) -> str:
        return endpoint(self.daemon[vid], self.zenoh_port + vid, self.tls)


def _addresses(cfg: LaunchConfig, layout, tls: bool) -> _Addresses:
    vids = [i + 1 for i in cfg.local]
    return _Addresses(layout.bridge_addr if layout else cfg.listen_addr,
                      {v: (layout.addr(v) if layout else cfg.listen_addr) for v in vids},
                      {v: (layout.addr(v) if layout else "127.0.0.1") for v in vids}, cfg.base_port + 150, tls)


def _write_sim_config(cfg: LaunchConfig, out_dir: Path, spawn: np.ndarray, layout, mav: dict[int, str],
                      mav_key: Path | None) -> Path:
    """sim.toml for this host's simulator, checked by the simulator's own loader (its message on a bad layout)."""
    import tomli_w

    hosts = {"host": layout.bridge_addr, "vehicle_hosts": [mav[i + 1] for i in cfg.local]} if layout else {}
    if mav_key is not None:  # the vehicles boot with it, as a PX4 keeps the key an earlier SETUP_SIGNING gave it
        hosts["mavlink_signing_key_file"] = str(mav_key)
    sim_toml = out_dir / "sim.toml"
    sim_toml.write_text(tomli_w.dumps({"sim": {**sim_tree(cfg, spawn), **hosts}}))
    load_sim_config(str(sim_toml))
    return sim_toml


def _daemon_args(cfg: LaunchConfig, layout, at: _Addresses, spawn: np.ndarray, k: int, planner: str, bundle: str,
                 out_dir: Path) -> list[str]:
    """The command line of this host's k-th daemon (vehicle cfg.local[k] + 1)."""
    local = cfg.local
    i = local[k]
    vid = i + 1
    args = [*(layout.exec_prefix(vid) if layout else []),
            sys.executable, "-m", "agent.daemon", "--id", str(vid), "--swarm", cfg.swarm,
            "--connect", f"udpin://{at.mav[vid]}:{cfg.base_port + 50 + k}",
            "--origin", f"{spawn[i][0]:.4f},{spawn[i][1]:.4f},0",
            "--listen", at.of(vid), "--peer", at.launcher(),
            # and every local daemon started before it: a configured endpoint is retried (Zenoh's connect retry, at
            # most 4 s apart) after a link is lost, where a peer learnt by gossip is not (a healed partition took
            # 30 s to rejoin on gossip alone: docs/stress.md#live-runs)
            *[x for w in local[:k] for x in ("--peer", at.of(w + 1))],
            "--rate-hz", str(cfg.rate_hz), "--nodes", str(cfg.nodes), "--planner", planner,
            "--summary", str(out_dir / f"agent{vid}.json")]
    return args + (["--bundle", bundle] if bundle else [])


class _Feeds:
    """The launcher's subscriptions on the swarm, drained into the monitor (and the view's events) every loop:
    statuses, the daemons' debug records, every host's ground truth and, when coverage is judged on the estimate,
    the beacons."""

    def __init__(self, bus, swarm: str, on_estimate: bool) -> None:
        from transport import keys, wire

        self.keys, self.wire = keys, wire  # imported once, not in every 50 ms loop
        self.status = bus.subscribe(keys.all_of(swarm, "status"), capacity=4096)
        self.debug_sub = bus.subscribe(keys.all_of(swarm, "debug"), capacity=1024)
        self.truth = bus.subscribe(keys.all_of(swarm, "truth"), capacity=64)
        # docs/design.md §6: with an estimator-error profile on, coverage is judged on what the swarm can know
        # (each vehicle's own estimate, from its beacons), and the true distance is reported beside it
        self.beacon = bus.subscribe(keys.all_of(swarm, "beacon"), capacity=4096) if on_estimate else None
        self.debug: dict = {}  # vehicle id -> its latest Debug record (the view's subgoals, paths and graph)

    def _records(self, sub, kind):
        w = self.wire
        for key, payload in sub.drain():
            try:
                yield w.decode(payload, expected=kind, key_id=self.keys.parse(key)[2])
            except (w.WireError, ValueError):
                continue

    def drain(self, mon: MissionMonitor, view) -> None:
        w = self.wire
        for st in self._records(self.status, w.Status):
            before = mon.statuses.get(st.vehicle_id, {}).get("phase")
            mon.on_status(st.vehicle_id, {"state": st.state, **st.info})
            after = st.info.get("phase")
            if view is not None and after != before:
                view.event(f"vehicle {st.vehicle_id}: {before or 'unheard'} -> {after}",
                           warning=after in ("external", "failsafe"))
        for d in self._records(self.debug_sub, w.Debug):
            self.debug[d.vehicle_id] = d
        for _key, payload in self.truth.drain():
            try:
                _, states = decode_truth_feed(payload)
            except FeedError:
                continue
            # every host's simulator publishes its share; the swarm is the union (by vehicle index)
            mon.on_truth([(st.vehicle_id, st.pos_ned_m) for st in states])
        if self.beacon is not None:
            for bcn in self._records(self.beacon, w.Beacon):
                mon.on_estimate(bcn.vehicle_id, bcn.pos_ned_m)

    def close(self) -> None:
        for sub in (self.status, self.debug_sub, self.truth, self.beacon):
            if sub is not None:
                sub.close()


def _stop_processes(agents: _Agents, sim: subprocess.Popen) -> tuple[bool, float | None]:
    """SIGTERM every daemon (a flying one lands under control before it exits), SIGKILL what is left after 60 s,
    then the simulator (it writes its summary: separation at every physics step). (all exited in time, the
    simulator's CPU seconds)."""
    agents.signal_all(signal.SIGTERM)
    clean = agents.wait(60.0)
    if not clean:
        agents.signal_all(signal.SIGKILL)
        agents.wait(5.0)
    sim_cpu_s = _proc_cpu_s(sim.pid)
    if sim.poll() is None:
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(sim.pid, signal.SIGKILL)
            sim.wait()
    return clean, sim_cpu_s


def _fly(cfg: LaunchConfig, out_dir: Path, layout, progress, stop_flag, faults=None) -> dict:
    from swarm import netns
    from swarm.monitor import MonitorConfig
    from swarm.peers import PeerProbe
    from transport import keys
    from transport.backend import SessionConfig, open_backend
    from transport.pki import session_security
    from transport.wire import Command, encode

    out_dir.mkdir(parents=True, exist_ok=True)
    plan = plan_mission(cfg)
    planner, bundle, planner_text = resolve_planner(cfg)
    n = cfg.agents
    local = cfg.local
    spawn = spawn_layout(cfg)
    host = f"launch-{local[0] + 1}"  # the command sender name: hosts must not shadow each other's sequence numbers
    signer, security_text = _operator(cfg, out_dir, host)
    tls, tls_text = _transport_pki(cfg, out_dir, local, host)
    at = _addresses(cfg, layout, tls is not None)
    mav_key, mav_text = _mavlink_key(cfg, out_dir)
    security_text += "; " + tls_text + "; " + mav_text
    sim_toml = _write_sim_config(cfg, out_dir, spawn, layout, at.mav, mav_key)
    print(f"[launch] {n} agents, task {plan.stages[0].task if len(plan.stages) == 1 else 'sequence'} "
          f"({sum(len(s.goals_ne_m) for s in plan.stages)} goals), planner: {planner_text}, control "
          f"{cfg.rate_hz:g} Hz / {cfg.nodes} nodes, run folder {out_dir}", file=progress, flush=True)
    from flight.nmpc import NmpcConfig, prebuild

    t_build = time.monotonic()
    # once here, not in N daemons waiting on the builder's lock
    how = prebuild(NmpcConfig(nodes=cfg.nodes, qp_interface=cfg.qp_interface))
    if not how.endswith("cached"):
        print(f"[launch] NMPC built ({how}) in {time.monotonic() - t_build:.1f} s; cached for the next runs",
              file=progress, flush=True)
    bus_tls, bus_acl = session_security(tls["operator"], cfg.swarm, "operator") if tls is not None else (None, "")
    bus = open_backend(SessionConfig(listen=(at.launcher(),), connect=tuple(cfg.peers), lease_ms=1000, tls=bus_tls,
                                     acl_json=bus_acl))
    peers = PeerProbe(cfg.peers)
    print(f"[launch] security: {security_text}", file=progress, flush=True)
    view, view_text = _open_view(cfg, out_dir, n)
    if view_text:
        print(f"[launch] {view_text}", file=progress, flush=True)
    view_radii = (SafetyConfig.for_estimator(cfg.estimator).d_safe_m, d_eff_m(cfg))  # d_safe, d_eff: drawn
    on_estimate = cfg.estimator != "mocap"
    feeds = _Feeds(bus, cfg.swarm, on_estimate)
    agents = _Agents()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # the simulator is a process of its own: nothing the launcher does can stall its physics
    sim_log = open(out_dir / "sim.log", "w")
    sim_tls = ["--truth-tls", tls["sim"].ca_cert, tls["sim"].cert, tls["sim"].key] if tls is not None else []
    sim = subprocess.Popen([sys.executable, "-m", "sim.cli", "run", "--config", str(sim_toml), "--out",
                            str(out_dir / "sim"), "--quiet", "--truth-connect", at.launcher(),
                            "--truth-swarm", cfg.swarm, "--truth-id", str(local[0]), *sim_tls],
                           stdout=sim_log, stderr=subprocess.STDOUT, env=env, preexec_fn=_die_with_parent)
    cpu_marks: dict[str, tuple] = {}  # (wall, launcher CPU, simulator CPU) when the mission starts and ends
    t0 = time.monotonic()
    t0_wall_ns = time.time_ns()
    c_start = time.process_time()
    truth_t, truth_p = [], []
    mon = MissionMonitor(plan, n, local, spawn_ne_to_ned(spawn), t0, judge_on_estimate=on_estimate,
                         cfg=MonitorConfig(join_timeout_s=cfg.join_timeout_s))
    cut = {"down_at": None, "up_at": None}  # --partition: when the link went down and came back (s after t0)
    interrupted = False
    control = None
    starts: dict[int, tuple[list[str], dict]] = {}  # vehicle id -> (argv, env): what the supervisor restarts
    sup = _Supervisor(cfg, [i + 1 for i in local], t0) if cfg.watchdog_s else None
    try:
        for k, i in enumerate(local):
            vid = i + 1
            args = _daemon_args(cfg, layout, at, spawn, k, planner, bundle, out_dir)
            cfg_path = _agent_toml(cfg, out_dir, vid, i, signer, tls, host, mav_key)
            if cfg_path:
                args += ["--config", str(cfg_path)]
            starts[vid] = (args, dict(env, **(sup.env(vid) if sup else {})))
            log = open(out_dir / f"agent{vid}.log", "w")
            agents.procs.append(subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=starts[vid][1],
                                                 preexec_fn=_die_with_parent))
        control = LaunchControl({i + 1: p for i, p in zip(local, agents.procs)}, layout, out_dir=out_dir,
                                swarm=cfg.swarm, tls=tls, agents=n,
                                endpoints=[at.launcher(), *(at.of(i + 1) for i in local)])
        mission_rec = plan.to_wire(int(time.time() * 1000), time.time())  # sequence numbers grow across runs
        if signer is not None:
            mission_rec = signer.sign(mission_rec)
        next_pub, next_print, next_sample = 0.0, 0.0, 0.0
        while True:
            now = time.monotonic()
            if stop_flag is not None and stop_flag():
                interrupted = True
                mon.interrupt()
                break
            if now >= next_pub:  # until every daemon has it (they gossip it on, too)
                next_pub = now + 1.0
                if not mon.mission_everywhere:
                    bus.publish(keys.key(cfg.swarm, "mission", 0), encode(mission_rec))
            feeds.drain(mon, view)
            if sim.poll() is not None:
                mon.end_reason = f"the simulator exited (code {sim.returncode}); see {out_dir / 'sim.log'}"
                break
            if now >= next_sample:
                next_sample = now + 0.05
                truth_t.append(now - t0)
                truth_p.append(mon.pos.copy())
            for line in peers.news():
                print(f"\n[launch] {line}", file=progress, flush=True)
            if layout and cfg.partition and mon.active_at is not None:
                _partition(cfg, layout, mon, cut, now - t0, progress, netns)
            if faults is not None:
                faults.step(now - t0, mon, control)
            if sup is not None:
                sup.step(now, agents, control, starts, local, out_dir)
            was_active = mon.active_at is not None
            step = mon.step(now, agents_exited=sum(p.poll() is not None for p in agents.procs))
            ended = step.ended
            if ended and mon.missing_at_end:  # name the peers never reached beside the vehicles never heard
                mon.end_reason = ended = ended + peers.why_missing()
            if not was_active and mon.active_at is not None:
                cpu_marks["active"] = (now, time.process_time(), _proc_cpu_s(sim.pid))
            if step.ended:
                cpu_marks["end"] = (now, time.process_time(), _proc_cpu_s(sim.pid))
                print(f"\n[launch] {ended}: landing every vehicle of this host", file=progress, flush=True)
                if view is not None:
                    view.event(f"{ended}: landing every vehicle of this host")
            if step.send_land:
                _land(bus, keys, cfg.swarm, local, host, encode, Command, signer)
            if step.stop:
                break
            if view is not None:
                view = _view_update(view, now - t0, mon, feeds.debug, view_radii, progress)
            if now >= next_print:
                next_print = now + 0.5
                _print_progress(progress, now - t0, mon)
            time.sleep(0.05)
    except KeyboardInterrupt:
        interrupted = True
        mon.interrupt()
    finally:
        if interrupted:
            print("\n[launch] interrupted: every vehicle lands under control, then the daemons stop", file=progress,
                  flush=True)
        if faults is not None and control is not None:
            faults.release(control)  # frozen daemons resumed, cut links healed: each lands its own vehicle
        clean, sim_cpu_s = _stop_processes(agents, sim)
        sim_log.close()
        peers.close()
        if sup is not None:
            sup.close()
        if layout and cut["down_at"] is not None and cut["up_at"] is None:
            netns.set_link(layout, int(cfg.partition[0]), True)
        feeds.close()
        bus.close()
        f = out_dir / "sim" / "summary.json"
        sim_summary = json.loads(f.read_text()) if f.exists() else {}
    reports = {}
    for i in local:
        f = out_dir / f"agent{i + 1}.json"
        reports[i + 1] = json.loads(f.read_text()) if f.exists() else None
    summary = _summary(cfg, plan, planner_text, sim_summary, reports, mon.coverage(), mon.statuses, agents, clean,
                       t0)
    # across hosts only the 20 Hz ground truth on Zenoh is shared; each simulator checks its own
    # vehicles at every physics step (min_separation_m above)
    summary["min_separation_all_hosts_20hz_m"] = round(mon.live_min_m, 3) if math.isfinite(mon.live_min_m) else None
    summary["host_vehicles"] = [i + 1 for i in local]
    summary["listen"] = at.launcher()
    summary["security"] = security_text
    summary["missing_vehicles"] = mon.missing()
    summary["peers"] = peers.report()
    if layout:
        summary["netns"] = {"bridge": layout.bridge_addr, "vehicles": {str(v): a for v, a in at.daemon.items()}}
    if cfg.partition:
        summary["partition"] = {"vehicle": int(cfg.partition[0]), **cut}
    if faults is not None:
        summary.update(faults.report())
    if sup is not None:
        summary.update(sup.wd.report())
    summary.update(_cpu_shares(cpu_marks, (t0, c_start, 0.0), sim_cpu_s))
    return _write_results(out_dir, summary, np.array(truth_t), np.array(truth_p), plan, view, t0_wall_ns, progress)


def _cpu_shares(marks: dict[str, tuple], start: tuple, sim_cpu_s: float | None) -> dict:
    """The simulator's and the launcher's CPU while the mission flew (start-up and reports excluded): ``marks``
    holds (wall, launcher CPU, simulator CPU) at "active" and "end"; without both, from ``start`` to now."""
    if "active" in marks and "end" in marks:
        (w0, l0, s0), (w1, l1, s1) = marks["active"], marks["end"]
    else:
        (w0, l0, s0), (w1, l1, s1) = start, (time.monotonic(), time.process_time(), sim_cpu_s)
    wall = max(w1 - w0, 1e-9)
    return {"simulator_cpu_pct_of_core": round(100 * (s1 - s0) / wall, 1) if s0 is not None and s1 is not None
            else None, "launcher_cpu_pct_of_core": round(100 * (l1 - l0) / wall, 1)}


def _write_results(out_dir: Path, summary: dict, truth_t: np.ndarray, truth_p: np.ndarray, plan, view, t0_wall_ns,
                   progress) -> dict:
    """summary.json first (nothing after it may lose the run's numbers), then truth.npz, the MCAP's end and the
    trajectory plot, then the summary printed. Returns the summary as written (plain JSON types)."""
    summary = json.loads(json.dumps(summary, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    np.savez_compressed(out_dir / "truth.npz", t_s=truth_t, pos_ned_m=truth_p)
    if view is not None:
        try:
            _view_close(view, out_dir, t0_wall_ns, summary)
        except Exception as e:  # noqa: BLE001 - a report artifact must not lose the run's numbers
            print(f"[launch] could not finish the MCAP log: {e}", file=progress)
    try:
        from swarm.report import plot_trajectories

        plot_trajectories(out_dir / "trajectories.png", truth_p, plan, summary)
    except Exception as e:  # noqa: BLE001 - a report artifact must not lose the run's numbers
        print(f"[launch] could not write the plot: {e}", file=progress)
    _print_summary(progress, summary, out_dir)
    return summary


def agent_reports(run_dir: Path) -> dict[int, dict]:
    """The daemons' reports in a launch run folder, by vehicle id: ``agent<id>.json``, not the replay state files
    beside them (``agent<id>.replay.json``)."""
    out = {}
    for f in Path(run_dir).glob("agent*.json"):
        if f.stem[5:].isdigit():
            out[int(f.stem[5:])] = json.loads(f.read_text())
    return dict(sorted(out.items()))


def _open_view(cfg: LaunchConfig, out_dir: Path, n: int):
    """The run's view: always its MCAP recording, and the live server with --foxglove. (None, why) if the Foxglove
    SDK cannot start (the run flies on, without the MCAP)."""
    from agent.view import SwarmView, is_loopback, parse_bind

    bind = parse_bind(cfg.foxglove) if cfg.foxglove else None
    try:
        view = SwarmView(n, out_dir / "run.mcap", bind, name=f"swarmd launch ({cfg.swarm})")
    except Exception as e:  # noqa: BLE001 - a port in use, a folder not writable: the flight goes on
        return None, f"no live view and no MCAP log: {e}"
    if bind is None:
        return view, ""
    text = f"live view: Foxglove, open connection ws://{bind[0]}:{view.port} (read-only; docs/viewing.md)"
    if not is_loopback(bind[0]):
        text += f"; WARNING: served on {bind[0]}, not loopback: anyone who reaches it sees the swarm"
    return view, text


def _view_update(view, t_s: float, mon, debug: dict, radii: tuple[float, float], progress):
    """One view step; a view that raises is closed and dropped (said once), never the run."""
    from agent.view import ViewState

    try:
        if not view.due(t_s):  # the state is built only when something is to be sent (20 Hz at most)
            return view
        stage = mon.plan.stages[mon.stage]
        phases = {v: st.get("phase", "?") for v, st in mon.statuses.items()}
        planner = {v: {"comm_ms_p50": st.get("comm_ms_p50"), "round_ms_p50": st.get("round_ms_p50")}
                   for v, st in mon.statuses.items()}
        d_safe_m, d_eff = radii
        view.update(t_s, ViewState(mon.pos, phases, stage.goals_ne_m, mon.covered_now(), mon.plan.altitude_m,
                                   d_safe_m, d_eff, debug, planner, mon.live_min_m))
        return view
    except Exception as e:  # noqa: BLE001
        print(f"\n[launch] live view stopped ({type(e).__name__}: {e}); the run goes on", file=progress, flush=True)
        view.close()
        return None


def _view_close(view, out_dir: Path, t0_wall_ns: int, summary: dict) -> None:
    """The events only known at the end (the daemons' reports, the simulator's log), then close the MCAP. They are
    stamped from the launch's start: each process counts its events from its own start, a moment later."""
    try:
        events = out_dir / "sim" / "events.jsonl"
        if events.exists():
            for line in events.read_text().splitlines():
                e = json.loads(line)
                view.event(f"vehicle {e['id'] + 1}: {e['event']}", name="sim",
                           log_time_ns=t0_wall_ns + int(1e9 * max(e["t_s"], 0.0)), channel="/sim/events")
        for vid, r in agent_reports(out_dir).items():
            for e in r.get("events", []):
                view.event(f"{e['kind']}: {e['text']}", name=f"agent{vid}",
                           log_time_ns=t0_wall_ns + int(1e9 * max(e["t_s"], 0.0)), channel=f"/agent{vid}/events")
        view.event(f"end: {summary['end_reason']}; min separation {summary['min_separation_m']} m, violations "
                   f"{summary['violation_steps']}")
    finally:
        view.close()  # what was recorded stays readable whatever the reports held


def _partition(cfg: LaunchConfig, layout, mon, cut: dict, t: float, progress, netns) -> None:
    """--partition: the vehicle's link goes down ``after`` s into the mission and comes back ``duration`` later."""
    vid, after, dur = cfg.partition
    if cut["down_at"] is None and t >= mon.active_at + after:
        netns.set_link(layout, int(vid), False)
        cut["down_at"] = round(t, 2)
        print(f"\n[launch] partition: vehicle {int(vid)}'s link is down for {dur:g} s", file=progress, flush=True)
    elif cut["down_at"] is not None and cut["up_at"] is None and t >= cut["down_at"] + dur:
        netns.set_link(layout, int(vid), True)
        cut["up_at"] = round(t, 2)
        print(f"\n[launch] partition: vehicle {int(vid)}'s link is back", file=progress, flush=True)


def _land(bus, keys, swarm: str, local: list[int], host: str, encode, Command, signer=None) -> None:
    seq = int(time.time() * 1000)
    for i in local:
        cmd = Command(i + 1, seq, time.time(), "land", host)
        bus.publish(keys.key(swarm, "cmd", 0), encode(signer.sign(cmd) if signer else cmd), realtime=True)


def _operator(cfg: LaunchConfig, out_dir: Path, host: str):
    """This host's throwaway operator key in the run folder (docs/security.md): its daemons trust only it, and
    it signs this launcher's mission and land commands. None with --insecure."""
    if cfg.insecure:
        return None, "insecure (--insecure): any process that reaches the swarm's Zenoh can task or stop it"
    from transport.signing import Signer, write_operator_key

    priv, pub = write_operator_key(out_dir / "keys", host, force=True)
    return Signer.from_file(priv), f"missions and commands signed by a throwaway operator key ({pub})"


def _mavlink_key(cfg: LaunchConfig, out_dir: Path) -> tuple[Path | None, str]:
    """This run's throwaway MAVLink 2 signing key (docs/flight.md#signing): the simulated vehicles and their
    daemons sign every frame with it and refuse the unsigned. None with --insecure."""
    if cfg.insecure:
        return None, "MAVLink unsigned (--insecure)"
    from flight.mavlink_io import write_signing_key

    path = out_dir / "keys" / "mavlink.key"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_signing_key(path, force=True)
    return path, f"MAVLink 2 signed both ways with a throwaway key ({path})"


def _transport_pki(cfg: LaunchConfig, out_dir: Path, local: list[int], host: str) -> tuple[dict | None, str]:
    """This host's TLS for Zenoh (docs/security.md#transport): certificates for its vehicles, its operator and its
    simulator in the run folder, from the swarm's CA (--pki) or a throwaway one. None: plain TCP (--insecure, or
    other hosts joined without a shared CA)."""
    from transport.pki import run_pki

    if cfg.insecure:
        return None, "Zenoh plain TCP (--insecure): any process that reaches it can put beacons and embeddings"
    if cfg.peers and not cfg.pki:
        return None, ("Zenoh plain TCP: hosts joined with --peer need one CA to share (--pki DIR, swarmd keys "
                      "init); any process that reaches it can put beacons and embeddings")
    files = run_pki(out_dir / "pki", cfg.swarm, [i + 1 for i in local], host, cfg.pki or None)
    where = f"the swarm's CA in {cfg.pki}" if cfg.pki else f"a throwaway CA ({out_dir / 'pki' / 'ca.pem'})"
    return files, f"Zenoh over mutual TLS with {where}, an ACL on every peer"


def plan_mission(cfg: LaunchConfig) -> MissionPlan:
    kw: dict = {"altitude_m": cfg.altitude_m, "time_limit_s": cfg.time_limit_s,
                **parse_task_params(list(cfg.task_params), cfg.task)}
    if cfg.task == "file" and cfg.goals_file:
        kw["path"] = cfg.goals_file
    if cfg.task == SEQUENCE:
        kw["stages"] = [{"task": "circle"}, {"task": "zone"}]
    # the same id on every host: a daemon takes the first copy and ignores the others
    return plan_from_task(cfg.task, cfg.agents, mission_id=f"{cfg.task}-{cfg.agents}-s{cfg.seed}",
                          vehicles=tuple(range(1, cfg.agents + 1)),
                          spacing_m=d_eff_m(cfg) + 2 * COVERAGE_M, **kw)


def d_eff_m(cfg: LaunchConfig) -> float:
    """The daemons' barrier radius: larger with a less accurate estimator (docs/flight.md#estimation)."""
    return design(SafetyConfig.for_estimator(cfg.estimator)).d_eff_m


def agent_tree(cfg: LaunchConfig, vid: int, i: int) -> dict:
    """What vehicle ``vid`` (index ``i``) needs beyond the daemon's defaults, as an agent config tree."""
    tree: dict = {}
    offset = cfg.host_clock_offset_s + (cfg.clock_offset_s[i] if i < len(cfg.clock_offset_s) else 0.0)
    if offset:
        tree["clock_offset_s"] = offset
    if cfg.emb_delay_s or cfg.layer_deadline_s != DEFAULT_DEADLINE_S or cfg.planner_wake != "arrival":
        tree["planner"] = {"layer_deadline_s": cfg.layer_deadline_s, "wake": cfg.planner_wake}
    if cfg.terminal_radius_m != DEFAULT_TERMINAL_RADIUS_M:
        tree["planner"] = {**tree.get("planner", {}), "terminal_radius_m": cfg.terminal_radius_m}
    if cfg.emb_delay_s or cfg.impair.active:
        imp = {**asdict(cfg.impair), "streams": list(cfg.impair.streams), "emb_delay_s": cfg.emb_delay_s,
               "seed": cfg.seed * 100 + vid}
        tree["transport"] = {"multicast_scouting": False, "impair": imp}
    if cfg.qp_interface != DEFAULT_QP_INTERFACE:
        tree["control"] = {"qp_interface": cfg.qp_interface}
    if cfg.profile_ticks:
        tree["control"] = {**tree.get("control", {}), "profile_ticks": True}
    if cfg.estimator != "mocap":
        tree["safety"] = {"estimator": cfg.estimator}
    if cfg.join_timeout_s != LaunchConfig.join_timeout_s:
        tree["safety"] = {**tree.get("safety", {}), "join_timeout_s": cfg.join_timeout_s}
    return tree


def _agent_toml(cfg: LaunchConfig, out_dir: Path, vid: int, i: int, signer=None, tls: dict | None = None,
                host: str = "", mav_key: Path | None = None) -> Path | None:
    import tomli_w

    tree = agent_tree(cfg, vid, i)
    if mav_key is not None:
        tree["link"] = {**tree.get("link", {}), "signing_key_file": str(mav_key)}
    if signer is not None:  # trust this host's operator only; the replay state stays in the run folder
        tree["security"] = {"operator_keys": [str(out_dir / "keys" / f"{signer.name}.pub")],
                            "replay_state": str(out_dir / f"agent{vid}.replay.json")}
    if tls is not None:  # the vehicle's certificate; missions and commands over the wire from this host's operator
        f = tls[f"vehicle-{vid}"]
        tree["security"] = {**tree.get("security", {}), "ca_cert": f.ca_cert, "cert": f.cert, "key": f.key,
                            "tls_operators": [host]}
        tree["transport"] = {**tree.get("transport", {}), "multicast_scouting": False}
    if not tree:
        return None
    p = out_dir / f"agent{vid}.toml"
    p.write_text(tomli_w.dumps(tree))
    return p


def sim_tree(cfg: LaunchConfig, spawn: np.ndarray) -> dict:
    """This host's simulator, as a ``[sim]`` config tree: its share of the spawn layout, and what a swarm
    needs from PX4 set as a user sets it (docs/px4.md)."""
    local = cfg.local
    b = cfg.base_port
    return {"vehicles": len(local), "bind_base_port": b, "send_base_port": b + 50, "first_sysid": local[0] + 1,
            "spawn_ne_m": spawn[local].round(4).tolist(), "failsafe_action": "hold",
            "offboard_loss_timeout_s": OFFBOARD_LOSS_MAX_S, "feed": {"enabled": False},
            "realism": {"enabled": cfg.realism, "estimator": cfg.estimator, "seed": cfg.seed}}


def spawn_layout(cfg: LaunchConfig) -> np.ndarray:
    """The whole swarm's spawn points, the same on every host: no two start inside each other's barrier."""
    return spawn_points(cfg.agents, cfg.seed, min_m=max(1.6, d_eff_m(cfg) + 0.2))


def _print_progress(out, t: float, mon: MissionMonitor) -> None:
    statuses, n, live_min = mon.statuses, mon.n, mon.live_min_m
    cov = mon.covered_now()
    phases: dict[str, int] = {}
    for s in statuses.values():
        phases[s.get("phase", "?")] = phases.get(s.get("phase", "?"), 0) + 1
    ph = " ".join(f"{k}:{v}" for k, v in sorted(phases.items())) or "starting"
    md_text = f"{live_min:.2f} m" if math.isfinite(live_min) else "-"
    missing = [v for v in range(1, n + 1) if v not in statuses]
    if missing:
        ph += " (not heard: " + (",".join(map(str, missing[:8])) + (",..." if len(missing) > 8 else "")) + ")"
    stage = f"stage {mon.stage + 1}/{len(mon.plan.stages)}"
    print(f"\r[launch] t {t:6.1f} s  goals {int(cov.sum()):2d}/{len(cov)} ({stage})"
          f"  min sep {md_text:>7}  agents {len(statuses)}/{n} {ph}   ",
          end="", file=out, flush=True)


def _summary(cfg, plan, planner_text, sim_summary, reports, cov, statuses, agents, clean, t0) -> dict:
    sep = sim_summary.get("separation", {})
    ticks = [r["ticks"] for r in reports.values() if r]
    cpu = [r["cpu"] for r in reports.values() if r]
    plans = [r["planner"] for r in reports.values() if r]
    ct = None
    if cov["covered_at"] is not None and cov["active_at"] is not None:
        ct = round(cov["covered_at"] - cov["active_at"], 3)
    uncovered = cov["uncovered_at_end"]
    med = lambda xs: round(float(np.median(xs)), 3) if xs else None
    return {
        "machine": _machine(), "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "planner": planner_text, "mission": {"id": plan.mission_id, "stages": [s.task for s in plan.stages],
                                             "goals": [len(s.goals_ne_m) for s in plan.stages],
                                             "altitude_m": plan.altitude_m, "time_limit_s": plan.time_limit_s},
        "end_reason": cov["end_reason"], "mission_active_s": cov["active_at"], "coverage_time_s": ct,
        "all_covered": ct is not None, "uncovered_at_end": uncovered, "estimator": cfg.estimator,
        "coverage_judged_on": "estimate" if cfg.estimator != "mocap" else "truth",
        "truth_goal_distance_max_m": cov["truth_goal_distance_max_m"],
        "min_separation_m": sep.get("min_distance_m"), "min_pair": sep.get("min_pair"),
        "violation_steps": sep.get("violation_steps"), "physics_steps": sep.get("steps"),
        "motor_saturation_max": max(sim_summary.get("motor_saturation_fraction", [0.0]) or [0.0]),
        "missed_ticks_pct_max": max((t["missed_pct"] for t in ticks), default=None),
        "missed_ticks_pct_median": med([t["missed_pct"] for t in ticks]),
        "nmpc_solve_ms_median": med([t["solve_ms_median"] for t in ticks if t["solve_ms_median"] is not None]),
        "nmpc_solve_ms_p99_max": max((t["solve_ms_p99"] for t in ticks if t["solve_ms_p99"] is not None), default=None),
        "planner_rounds_median": med([p["rounds"] for p in plans]),
        "planner_round_ms_median": med([p["round_ms_median"] for p in plans if p.get("round_ms_median") is not None]),
        # the paper's Table I as the daemons saw it: medians of the agents' medians, the worst agent's p99
        "planner_round_ms_p99_max": _max_of(plans, "round_ms_p99"),
        "planner_inference_ms_median": med([p["inference_ms_median"] for p in plans
                                            if p.get("inference_ms_median") is not None]),
        "planner_comm_delay_ms_median": med([p["comm_delay_ms_median"] for p in plans
                                             if p.get("comm_delay_ms_median") is not None]),
        "planner_comm_delay_ms_p99_max": _max_of(plans, "comm_delay_ms_p99"),
        "planner_layers_full_fraction_min": min((p["layers_full_fraction"] for p in plans
                                                 if p.get("layers_full_fraction") is not None), default=None),
        # every (round, layer, neighbour) a daemon aggregated without, summed over the daemons, by cause
        "planner_layer_misses": {c: sum(p.get("layer_misses", {}).get(c, 0) for p in plans) for c in MISS_CAUSES},
        # in flight (take-off to touchdown), start-up excluded; whole life beside it
        "agent_cpu_pct_of_core_flying": [c.get("flying_core_pct") for c in cpu],
        "agent_cpu_pct_of_core_life": [round(100 * c["process_s"] / max(c["wall_s"], 1e-9), 1) for c in cpu],
        "total_cpu_pct_of_machine": round(sum(c.get("flying_core_pct") or 0.0 for c in cpu)
                                          / (os.cpu_count() or 1), 1) if cpu else None,
        "agents_reported": sum(r is not None for r in reports.values()), "clean_shutdown": clean,
        "agent_phases_at_end": {str(k): (r or {}).get("phase") for k, r in reports.items()},
        "refusals": {str(k): r["refusal"] for k, r in reports.items() if r and r.get("refusal")},
        "wall_s": round(time.monotonic() - t0, 1),
    }


def _max_of(rows: list[dict], key: str) -> float | None:
    return max((r[key] for r in rows if r.get(key) is not None), default=None)


def _proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a child from /proc (Linux); None elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _machine() -> str:
    import platform

    return f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"


def _print_summary(out, s: dict, out_dir: Path) -> None:
    ct = s["coverage_time_s"]
    print(f"\n[launch] coverage time {ct if ct is not None else 'not all covered'} s"
          f" | min separation {s['min_separation_m']} m, violations {s['violation_steps']}"
          f" | missed ticks max {s['missed_ticks_pct_max']} % | NMPC median {s['nmpc_solve_ms_median']} ms"
          f" | agents' CPU in flight {s['total_cpu_pct_of_machine']} % of the machine (simulator "
          f"{s['simulator_cpu_pct_of_core']} %, launcher {s['launcher_cpu_pct_of_core']} % of a core)"
          f" | end: {s['end_reason']}",
          file=out, flush=True)
    for u in s["uncovered_at_end"]:
        print(f"[launch] uncovered: goal {u['goal']} at {u['ne_m']} (nearest robot {u['nearest_m']} m)", file=out)
    for k, why in s["refusals"].items():
        print(f"[launch] agent {k} refused: {why}", file=out)
    print(f"[launch] run folder: {out_dir} (summary.json, trajectories.png, run.mcap)", file=out, flush=True)


def _partition_arg(text: str) -> tuple[float, float, float] | tuple[()]:
    if not text:
        return ()
    try:
        vid, after, dur = text.split(":")
        return (float(int(vid)), float(after), float(dur))
    except ValueError:
        raise ValueError(f"--partition {text!r}: expected VEHICLE:AFTER_S:DURATION_S, e.g. 2:10:5") from None


def _range(text: str) -> tuple[int, int]:
    if not text:
        return (0, 0)
    try:
        a, _, b = text.partition("-")
        return (int(a), int(b or a))
    except ValueError:
        raise ValueError(f"--host-vehicles {text!r}: expected FIRST-LAST, e.g. 3-4") from None


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="swarmd launch", description=__doc__.split("\n\n")[0])
    L = LaunchConfig  # every default is the config's own
    p.add_argument("--agents", type=int, default=L.agents)
    p.add_argument("--task", default=L.task, choices=[*TASKS, SEQUENCE],
                   help=f"{task_help()}; {SEQUENCE}: circle, then zone")
    p.add_argument("--goals-file", default="", help="for --task file: JSON [[n, e], ...] or CSV n,e lines")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a task parameter, VALUE as JSON (e.g. radius_m=6, 'center_ne_m=[10, 10]'), checked against "
                        "the task's registered parameters; repeatable")
    p.add_argument("--seed", type=int, default=L.seed, help="spawn layout and realism noise")
    p.add_argument("--rate-hz", type=float, default=L.rate_hz, help="control rate (20 Hz fits 10 agents on 2 cores)")
    p.add_argument("--nodes", type=int, default=L.nodes)
    p.add_argument("--planner", default=L.planner, choices=["auto", "gatp", "hungarian"])
    p.add_argument("--bundle", default="")
    p.add_argument("--time-limit", type=float, default=L.time_limit_s)
    p.add_argument("--altitude", type=float, default=L.altitude_m)
    p.add_argument("--no-realism", action="store_true")
    p.add_argument("--base-port", type=int, default=L.base_port)
    p.add_argument("--emb-delay", type=float, default=0.0, help="one-way delay on GATP embeddings, s")
    p.add_argument("--layer-deadline", type=float, default=L.layer_deadline_s,
                   help="how long a GATP layer waits for its neighbours, s (the delay study: delay + margin)")
    p.add_argument("--terminal-radius", type=float, default=L.terminal_radius_m, metavar="M",
                   help="the GATP planner's local terminal rule: a goal this close that no neighbour is nearer to "
                        "is taken (docs/planner.md#the-terminal-rule); 0: the paper's planner")
    p.add_argument("--planner-wake", default=L.planner_wake, choices=["arrival", "tick"],
                   help="compute a GATP layer when its embeddings arrive (default) or at the next control tick")
    p.add_argument("--qp-interface", default=L.qp_interface, choices=QP_INTERFACES,
                   help="the daemons' NMPC QP path: riccati (swarmd's own IPM, default), direct (hpipm) or "
                        "casadi (CasADi's conic) (docs/flight.md#solver)")
    p.add_argument("--estimator", default=L.estimator, choices=sorted(ESTIMATE_P99_M),
                   help="position-estimate error: mocap (a few cm, the paper's) or px4-sih (PX4 EKF2 on SIH: "
                        "~0.25 m wandering bias), in the simulator and in the daemons' barrier budget")
    p.add_argument("--host-vehicles", default="", metavar="FIRST-LAST",
                   help="run only these vehicle ids here (ids and the spawn layout are the whole swarm's)")
    p.add_argument("--peer", action="append", default=[], help="another launch host's Zenoh endpoint (repeatable)")
    p.add_argument("--clock-offset", type=float, default=0.0, help="added to this host's daemons' swarm clocks, s")
    p.add_argument("--listen-addr", default=L.listen_addr, metavar="ADDR",
                   help="this host's address the other hosts reach (the launcher and its daemons listen on it); "
                        "default loopback: one host")
    p.add_argument("--join-timeout", type=float, default=L.join_timeout_s, metavar="S",
                   help="a vehicle of the swarm never heard this long after the first take-off lands everyone "
                        "(exit 1, naming it)")
    p.add_argument("--netns", action="store_true",
                   help="every daemon in its own network namespace on a bridge, as on a field network (root)")
    p.add_argument("--insecure", action="store_true",
                   help="plain Zenoh and unsigned missions and commands (by default Zenoh runs over mutual TLS with "
                        "a throwaway CA, and a throwaway operator key in the run folder signs what the launcher "
                        "sends; the daemons trust only it)")
    p.add_argument("--pki", default="", metavar="DIR",
                   help="the swarm's CA folder (swarmd keys init): every host of a multi-host swarm gives the same "
                        "one, so that they join over TLS")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default="", metavar="HOST:PORT",
                   help="serve a live Foxglove view of the run (read-only; default 127.0.0.1:8765; another address "
                        "than loopback must be given and is warned about): docs/viewing.md")
    p.add_argument("--watchdog", type=float, default=0.0, metavar="S",
                   help="supervise the daemons as the shipped systemd unit does: a daemon silent S seconds is aborted "
                        "and started again (Restart=on-failure); default off")
    p.add_argument("--partition", default="", metavar="VEHICLE:AFTER_S:DURATION_S",
                   help="with --netns: take the vehicle's link down AFTER_S into the mission for DURATION_S")
    p.add_argument("--out", help="run folder (default ./runs/<timestamp>)")
    a = p.parse_args(argv)
    try:
        cfg = LaunchConfig(agents=a.agents, task=a.task, goals_file=a.goals_file, task_params=tuple(a.param),
                           seed=a.seed, rate_hz=a.rate_hz,
                           nodes=a.nodes, planner=a.planner, bundle=a.bundle, time_limit_s=a.time_limit,
                           altitude_m=a.altitude, realism=not a.no_realism, base_port=a.base_port,
                           emb_delay_s=a.emb_delay, layer_deadline_s=a.layer_deadline,
                           planner_wake=a.planner_wake, terminal_radius_m=a.terminal_radius,
                           qp_interface=a.qp_interface, estimator=a.estimator,
                           host_vehicles=_range(a.host_vehicles), peers=tuple(a.peer),
                           host_clock_offset_s=a.clock_offset, listen_addr=a.listen_addr,
                           join_timeout_s=a.join_timeout, netns=a.netns, partition=_partition_arg(a.partition),
                           insecure=a.insecure, pki=a.pki, foxglove=a.foxglove, watchdog_s=a.watchdog)
        plan_mission(cfg)
        resolve_planner(cfg)
        if cfg.pki:
            from transport.pki import check_ca

            check_ca(cfg.pki, cfg.swarm)  # PkiError (a ValueError): one line naming the file
    except (ValueError, MissionError) as e:
        print(f"swarmd launch: {e}", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    stop = {"n": 0}

    def on_int(signum, frame):
        stop["n"] += 1
        if stop["n"] > 1:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_int)
    signal.signal(signal.SIGTERM, on_int)
    from swarm.netns import NetnsError

    try:
        s = run_launch(cfg, out, stop_flag=lambda: stop["n"] > 0)
    except (NetnsError, OSError) as e:  # namespaces that cannot be built, an address this host does not have
        print(f"swarmd launch: {e}", file=sys.stderr)
        return 2
    ok = s["violation_steps"] == 0 and s["agents_reported"] == len(cfg.local) and not s["missing_vehicles"]
    return 0 if ok and not stop["n"] else (130 if stop["n"] else 1)
