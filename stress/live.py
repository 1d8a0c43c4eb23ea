"""``swarmd stress --live``: a scenario's runs flown as real launches, on the wall clock.

Each run is the ``swarmd launch`` its cell and seed stand for (``stress.harness.launch_config``: the same
mission, spawn layout, planner and delay settings as the harness): the real daemons and the simulator as
processes, over real Zenoh with the daemons' own impairment wrapper (the scenario's ``network`` section and
the cell's D/2 on embeddings). The fault timeline acts on the processes and the network itself:

- ``kill``: SIGKILL to the vehicle's daemon; ``freeze``: SIGSTOP, then SIGCONT after ``duration_s``;
- ``partition`` (with network namespaces, root): every address of the other side is blackholed in each
  side's namespace, both ways, so packets vanish as beyond radio range; the simulator's MAVLink and the
  launcher stay reachable to both sides (Zenoh peers do not relay for others);
- ``link-loss`` (namespaces): the vehicle's namespace and the root namespace blackhole each other, so its
  MAVLink link (and the launcher's Zenoh endpoint, on the same address) carries nothing either way;
- ``hang`` (live only): SIGSTOP and no SIGCONT; the launcher's watchdog (``swarmd launch --watchdog``, as
  systemd's on a drone) aborts the daemon and starts it again, and the new daemon must find its vehicle in
  PX4's hands and only observe;
- ``session-restart`` (live only): SIGHUP to the daemon, which reads its [security] files again and restarts
  its Zenoh session in flight; its log says when data came again;
- ``insider`` (live only): a process holding the vehicle's own swarm certificate (stress/insider.py) puts
  malformed and oversized messages on every key at ``rate_hz`` for ``duration_s``, through the launcher's
  Zenoh endpoint; the result counts what it sent and what the daemons refused.

Events that change the simulator's estimator or a daemon's clock mid-flight (``estimate-*``,
``clock-skew``) and radio range (``network.range_m``) exist in the harness only; a live scenario that names
them is refused in one line. The result of a run has the harness's JSON shape, so the tables are the same.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from agent.config import ImpairSection
from agent.configtree import ConfigError
from stress.harness import LINK_LOSS_WATCH_S
from stress.scenario import EventSection, Scenario

LIVE_EVENTS = ("kill", "freeze", "partition", "link-loss", "insider", "hang", "session-restart")
WATCHDOG_S = 2.0  # a run with a hang: the launcher's watchdog, the shipped unit's WatchdogSec
NETNS_EVENTS = ("partition", "link-loss")
GROUND_M = 0.05  # a faulted vehicle this low (truth, 20 Hz feed) has touched the ground


def netns_available() -> bool:
    return sys.platform.startswith("linux") and os.geteuid() == 0


def check_live(sc: Scenario, netns: bool) -> None:
    """Refuse, in one line, what a live run cannot do."""
    if sc.network.range_m:
        raise ConfigError("scenario.network.range_m: radio range is harness-only (a live run has no ground truth "
                          "between the daemons to cut links by)")
    for k, e in enumerate(sc.timeline):
        if e.event not in LIVE_EVENTS:
            raise ConfigError(f"scenario.timeline[{k}].event: {e.event!r} is harness-only (it changes the "
                              f"simulator's estimator or a daemon's clock in flight); live: {', '.join(LIVE_EVENTS)}")
        if e.event in NETNS_EVENTS and not netns:
            raise ConfigError(f"scenario.timeline[{k}].event: a live {e.event} cuts a real link, which needs "
                              "network namespaces: run as root on Linux (without --no-netns)")


class LiveTimeline:
    """The fault timeline against a running launch: decides what is due from the monitor's time (the mission's
    start) and acts through ``swarm.launch.LaunchControl``; watches the faulted vehicles' true height."""

    def __init__(self, events: tuple[EventSection, ...], agents: int) -> None:
        self.pending = sorted(events, key=lambda e: e.after_active_s)
        self.n = agents
        self.log: list[dict] = []
        self._undo: list[tuple[float, str, tuple]] = []  # (at, what, args): resumes and heals still to come
        self._alt: dict[int, dict] = {}  # vehicle id -> start / min height, touched the ground
        self._watch_until: dict[int, float] = {}  # vehicle id -> watched until (s since the launch's start)
        self.insiders: list[dict] = []  # each insider's own report (stress/insider.py), after release()
        self._killed: set[int] = set()
        self._hung: list[int] = []  # hung daemons: continued at release if the watchdog has not replaced them

    def _pairs(self, side: tuple[int, ...]) -> list[tuple[int, int]]:
        return [(a, b) for a in side for b in range(1, self.n + 1) if b not in side]

    def step(self, t_s: float, mon, ctl) -> None:
        active = mon.active_at
        while self.pending and active is not None and t_s >= active + self.pending[0].after_active_s:
            e = self.pending.pop(0)
            entry = {"t_s": round(t_s, 3), "event": e.event, "duration_s": e.duration_s}
            if e.event == "partition":
                for a, b in self._pairs(e.side):
                    ctl.cut(a, b, True)
                self._undo.append((t_s + e.duration_s, "heal", e.side))
                self.log.append({**entry, "side": list(e.side)})
                continue
            v = e.vehicle
            if e.event == "insider":  # not a fault of the vehicle itself: nothing of its height to watch
                ctl.insider(v, e.duration_s, e.rate_hz, len(self.log))
                self.log.append({**entry, "vehicle": v, "rate_hz": e.rate_hz})
                continue
            if e.event == "session-restart":  # the daemon restarts its own Zenoh session (agent.daemon)
                ctl.signal(v, signal.SIGHUP)
                self.log.append({**entry, "vehicle": v})
                continue
            alt = -float(mon.pos[v - 1][2])
            self._alt[v] = {"start_alt_m": alt, "min_alt_m": alt, "touched_ground": False}
            self.log.append({**entry, "vehicle": v})
            if e.event == "kill":
                self._killed.add(v)
                if not ctl.signal(v, signal.SIGKILL):
                    self.log[-1]["note"] = "its daemon had exited already"
                self._watch_until[v] = float("inf")
            elif e.event == "freeze":
                ctl.signal(v, signal.SIGSTOP)
                self._undo.append((t_s + e.duration_s, "resume", (v,)))
                self._watch_until[v] = t_s + e.duration_s
            elif e.event == "hang":  # the watchdog ends it (swarm/supervisor.py); watched to the end
                ctl.signal(v, signal.SIGSTOP)
                self._hung.append(v)
                self._watch_until[v] = float("inf")
            else:  # link-loss
                ctl.cut(v, None, True)
                self._undo.append((t_s + e.duration_s, "link-back", (v,)))
                self._watch_until[v] = t_s + e.duration_s + LINK_LOSS_WATCH_S
        for item in [u for u in self._undo if t_s >= u[0]]:
            self._undo.remove(item)
            self._apply_undo(item, ctl, t_s)
        for v, d in self._alt.items():
            # the swarm's own landing at the mission's end is not a fault's height loss: a vehicle whose daemon runs
            # (resumed, restarted) lands then; a killed daemon's vehicle stays in PX4's Hold, and is watched on
            if t_s <= self._watch_until[v] and (mon.pos_at_end is None or v in self._killed):
                h = -float(mon.pos[v - 1][2])
                d["min_alt_m"] = min(d["min_alt_m"], h)
                d["touched_ground"] |= h <= GROUND_M

    def _apply_undo(self, item: tuple, ctl, t_s: float | None) -> None:
        _, what, args = item
        if what == "heal":
            for a, b in self._pairs(args):
                ctl.cut(a, b, False)
            self.log.append({"t_s": None if t_s is None else round(t_s, 3), "event": "heal", "side": list(args)})
        elif what == "resume":
            ctl.signal(args[0], signal.SIGCONT)
            self.log.append({"t_s": None if t_s is None else round(t_s, 3), "event": "resume", "vehicle": args[0]})
        else:
            ctl.cut(args[0], None, False)
            self.log.append({"t_s": None if t_s is None else round(t_s, 3), "event": "link-back", "vehicle": args[0]})

    def release(self, ctl) -> None:
        """Before the launcher stops the daemons: resume the frozen, heal the cut, stop an insider, so each can
        land its vehicle."""
        for item in self._undo:
            self._apply_undo(item, ctl, None)
        self._undo.clear()
        for v in self._hung:  # a daemon the watchdog started again is running: SIGCONT does nothing to it
            ctl.signal(v, signal.SIGCONT)
        self.insiders = ctl.stop_insiders()

    def report(self) -> dict:
        loss = {str(v): round(d["start_alt_m"] - d["min_alt_m"], 3) for v, d in self._alt.items()}
        return {"faults_injected": self.log, "fault_height_loss_m": loss,
                "fault_touched_ground": sorted(v for v, d in self._alt.items() if d["touched_ground"]),
                "insiders": self.insiders}


def live_launch_config(sc: Scenario, task: str, delay_total_s: float, seed: int, netns: bool, foxglove: str = ""):
    from stress.harness import launch_config

    n = sc.network
    imp = ImpairSection(delay_s=n.delay_s, jitter_s=n.jitter_s, loss=n.loss, streams=n.streams, burst_len=n.burst_len,
                        duplicate=n.duplicate, duplicate_delay_s=n.duplicate_delay_s)
    hang = any(e.event == "hang" for e in sc.timeline)
    return replace(launch_config(sc, task, delay_total_s, seed), impair=imp, netns=netns, swarm="stress",
                   foxglove=foxglove, watchdog_s=WATCHDOG_S if hang else 0.0)


def run_one_live(sc: Scenario, task: str, delay_total_s: float, seed: int, run_dir: Path, *, netns: bool,
                 stop_flag=None, foxglove: str = "") -> dict | None:
    """One live run; its launch folder is ``run_dir``. None when it was interrupted (not a result)."""
    from swarm.launch import run_launch

    lc = live_launch_config(sc, task, delay_total_s, seed, netns, foxglove)
    timeline = LiveTimeline(sc.timeline, sc.agents) if sc.timeline else None
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "launch.log", "w") as log:
        s = run_launch(lc, run_dir, progress=log, stop_flag=stop_flag, faults=timeline)
    if s["end_reason"] == "interrupted":
        return None
    return result_of(sc, task, delay_total_s, seed, s, run_dir)


def _refused(reports: dict) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in reports.values():
        for part in ("neighbours_rejected", "operator_records_refused"):
            for k, n in (r.get(part) or {}).items():
                out[k] = out.get(k, 0) + int(n)
    return dict(sorted(out.items()))


def result_of(sc: Scenario, task: str, delay_total_s: float, seed: int, s: dict, run_dir: Path) -> dict:
    """A launch summary in the harness's run-result shape (stress.harness.LockstepSwarm.result)."""
    import json

    from swarm.launch import agent_reports

    ticks = [r["ticks"] for r in agent_reports(run_dir).values()]
    flying = sum(t["on_time"] + t["missed"] for t in ticks)
    f = run_dir / "sim" / "summary.json"
    sim = json.loads(f.read_text()) if f.exists() else {}
    touch = sim.get("max_touchdown_speed_mps") or [float("nan")]
    armed = [st["id"] + 1 for st in sim.get("final_state", []) if st["armed"]]
    killed = {e.vehicle for e in sc.timeline if e.event == "kill"}
    ct = s["coverage_time_s"]
    pair = s.get("min_pair") or []
    return {
        "task": task, "delay_total_s": delay_total_s, "seed": seed, "agents": sc.agents, "mode": "live",
        "netns": bool(s.get("netns")),
        "coverage_time_s": ct, "all_covered": ct is not None,
        "coverage_time_entered_s": ct if ct is not None else sc.time_limit_s,
        "end_reason": s["end_reason"], "mission_active_s": s["mission_active_s"],
        "truth_goal_distance_max_m": s["truth_goal_distance_max_m"], "uncovered_at_end": s["uncovered_at_end"],
        "min_separation_m": s["min_separation_m"], "violation_steps": s["violation_steps"],
        "min_separation_vehicles": [i + 1 for i in pair] if s["min_separation_m"] else None,
        "physics_steps": s["physics_steps"],
        "fallback_ticks_pct": round(100.0 * sum(t["fallback"] for t in ticks) / max(flying, 1), 3),
        "missed_ticks_pct_max": s["missed_ticks_pct_max"],
        "overruns": 0, "late_slots": sum(t["late"] for t in ticks), "faults": sum(t["faults"] for t in ticks),
        "planner_rounds_median": s["planner_rounds_median"],
        "phases_at_end": list(s["agent_phases_at_end"].values()),
        "sim_time_s": s["wall_s"], "wall_s": s["wall_s"], "speed_x_real_time": 1.0,
        "faults_injected": s.get("faults_injected", []),
        "insiders": s.get("insiders", []),
        # what the daemons refused of what reached them (wire records, operator records): an insider's traffic
        "daemons_refused": _refused(agent_reports(run_dir)),
        "fault_height_loss_m": s.get("fault_height_loss_m", {}),
        "fault_touched_ground": s.get("fault_touched_ground", []),
        "max_touchdown_mps": round(float(np.max(touch)), 3),
        # the simulator's last word on every vehicle: none may be left armed
        "armed_at_end": armed,
        # a vehicle whose daemon the timeline killed has nobody to land it (in the field: the operator's own
        # link); any other vehicle left armed fails the suite
        "armed_at_end_unexpected": [v for v in armed if v not in killed],
        "agents_reported": s["agents_reported"], "clean_shutdown": s["clean_shutdown"],
        "total_cpu_pct_of_machine": s["total_cpu_pct_of_machine"],
        "compute": "live", "machine": s["machine"], "launch_folder": str(run_dir),
    }
