"""The lockstep harness: N drones in simulated time, through the daemon's own cores, on one core.

Every drone is what ``swarmd agent`` builds (``agent.daemon.flight_session`` and ``Agent``): the PX4 link,
controller, NMPC and failure ladder, beacons, liveliness, clock offsets, the GATP rounds and the mission.
They fly the simulator's world (physics, PX4-like inner loops, commander, land detector, realism) over the
in-memory transport, whose receive side goes through the daemon's impairment wrapper
(``transport.impair``) timed by simulated time. The launcher's mission monitor (``swarm.monitor``) decides
coverage and the end of the run, exactly as in ``swarmd launch``. One control slot, in the order the
daemon's runner uses: physics to now, MAVLink in, each session's control tick (neighbours from beacons),
then each agent's tick (beacons, rounds, status, commands).

Computation takes simulated time drawn from a profile measured on live daemons (stress/compute.py). What it
does not model yet (docs/stress.md): GATP inference time, and GATP layers are computed at control ticks (the
daemon's ``planner.wake = "tick"``), not the instant their embeddings arrive.

Deterministic: no wall clock enters a decision, every random stream is seeded from the run's seed, and the
in-memory hub is private to the run. ``trajectory_sha256`` hashes the ground truth at every control tick.
"""

from __future__ import annotations

import hashlib
import heapq
import itertools
import math
import os
import time

import numpy as np

from agent.config import AgentConfig
from agent.configtree import build
from agent.daemon import Agent, flight_session, make_planner
from agent.rounds import delay_settings
from flight.nmpc import EcbfNmpc, NmpcConfig
from sim.config import SimConfig
from sim.world import SimWorld
from stress.compute import ComputeProfile, load_profile
from stress.scenario import Scenario
from swarm.launch import LaunchConfig, agent_tree, plan_mission, sim_tree, spawn_layout
from swarm.monitor import MissionMonitor
from transport import keys
from transport.backend import MemoryBackend
from transport.impair import Impaired, LinkImpairment, stream_rules
from transport.wire import Beacon, Command, Status, WireError, decode, encode

SWARM = "stress"
LINK_LOSS_WATCH_S = 3.0  # after a MAVLink link comes back, how long its vehicle's height is still watched
_runs = itertools.count()
_NMPC: dict[NmpcConfig, EcbfNmpc] = {}  # one build per process and NMPC config; every drone flies a clone


def _nmpc(cfg: NmpcConfig, airframe) -> EcbfNmpc:
    """A clone of the solver built for ``cfg`` (the drone's own ``control.nmpc``)."""
    if cfg not in _NMPC:
        _NMPC[cfg] = EcbfNmpc(airframe, cfg)
    return _NMPC[cfg].clone()


def launch_config(sc: Scenario, task: str, delay_total_s: float, seed: int) -> LaunchConfig:
    """The ``swarmd launch`` run this cell and seed stand for: the same mission, spawn layout and settings."""
    d, deadline = delay_settings(delay_total_s)
    return LaunchConfig(agents=sc.agents, task=task, seed=seed, rate_hz=sc.control.rate_hz, nodes=sc.control.nodes,
                        planner=sc.planner, bundle=sc.bundle, time_limit_s=sc.time_limit_s, altitude_m=sc.altitude_m,
                        realism=sc.realism, emb_delay_s=d, layer_deadline_s=deadline, planner_wake="tick",
                        qp_interface=sc.control.qp_interface, estimator=sc.estimator,
                        terminal_radius_m=sc.terminal_radius_m)


def check_launches(sc: Scenario) -> None:
    """Every run's launch settings, built before any run starts: a swarm its field cannot hold at its barrier
    radius (50 agents on the px4-sih estimator) is refused in one line here, not as a worker's traceback."""
    from agent.configtree import ConfigError

    for task, delay in sc.cells():
        for seed in sc.seed_list:
            try:
                launch_config(sc, task, delay, seed)
            except ValueError as e:
                raise ConfigError(f"scenario ({task}, D = {delay:g} s, seed {seed}): {e}") from None


def _rules(sc: Scenario, emb_delay_s: float) -> dict[str, LinkImpairment]:
    return stream_rules(sc.network.rule(0.0), sc.network.streams, emb_delay_s)


class LockstepSwarm:
    def __init__(self, sc: Scenario, task: str, delay_total_s: float, seed: int, *,
                 profile: ComputeProfile | None = None) -> None:
        """``profile``: a compute profile object in place of the scenario's named one (tests)."""
        self.sc, self.task, self.delay_total_s, self.seed = sc, task, delay_total_s, seed
        lc = launch_config(sc, task, delay_total_s, seed)
        self.plan = plan_mission(lc)
        spawn = spawn_layout(lc)
        n = sc.agents
        self.world = SimWorld(build(SimConfig, sim_tree(lc, spawn), "sim"))  # no sockets: bytes in and out
        self.now_s = 0.0
        self.dt_s = 1.0 / sc.control.rate_hz
        hub = f"stress-{os.getpid()}-{next(_runs)}"
        self.bus = MemoryBackend(hub)
        self.status_sub = self.bus.subscribe(keys.all_of(SWARM, "status"), capacity=4096)
        on_estimate = sc.estimator != "mocap"
        self.beacon_sub = self.bus.subscribe(keys.all_of(SWARM, "beacon"), capacity=4096) if on_estimate else None
        kind = "gatp" if sc.planner == "gatp" else "hungarian"
        d, _ = delay_settings(delay_total_s)
        rules = _rules(sc, d)
        # links cut by a scheduled partition or by radio range (transport.impair's gate)
        self._cuts: list[tuple[float, frozenset[int]]] = []  # (heals at, one side's vehicle ids)
        gated = sc.network.range_m > 0 or any(e.event == "partition" for e in sc.timeline)
        self.links: list[Impaired] = []
        self.sessions, self.agents = [], []
        self._clock_skew = [0.0] * n  # each daemon's swarm clock minus the harness's (a clock-skew event steps it)
        for i in range(n):
            vid = i + 1
            tree = agent_tree(lc, vid, i)
            tree.pop("transport", None)  # the harness's own network below
            tree = {**tree, "id": vid, "swarm": SWARM,
                    "link": {"origin_ned_m": [float(spawn[i][0]), float(spawn[i][1]), 0.0]},
                    "transport": {"backend": "memory", "debug_hz": 0.0},  # no viewer in the harness
                    "control": {**tree.get("control", {}), "rate_hz": sc.control.rate_hz, "nodes": sc.control.nodes},
                    "planner": {**tree.get("planner", {}), "kind": kind, "bundle": sc.bundle, "wake": "tick"}}
            cfg = build(AgentConfig, tree, "agent")
            be = MemoryBackend(hub)
            if rules or gated:
                be = Impaired(be, vid, rules, lambda: self.now_s, seed=seed * 100 + vid,
                              gate=self._link_up if gated else None, lease_s=cfg.transport.lease_ms / 1000.0)
                self.links.append(be)
            session = flight_session(cfg, nmpc=_nmpc(cfg.control.nmpc, self.world.airframe))
            self.sessions.append(session)
            self.agents.append(Agent(cfg, be, session, make_planner(cfg, be),
                                     swarm_clock=lambda i=i: self.now_s + self._clock_skew[i]))
        # computation in simulated time (stress/compute.py): each solved tick takes a drawn duration; the
        # drone's loop is busy meanwhile (slots it cannot start are late, as in the runner) and its output
        # reaches the vehicle at the end of the tick
        self.profile = profile or (None if sc.compute == "zero" else load_profile(sc.compute))
        self._rng_c = [np.random.default_rng([seed, vid, 11]) for vid in range(1, n + 1)]
        if self.profile is not None:
            for i, s in enumerate(self.sessions):
                s.ctrl.solve_time_model = (lambda _r, i=i: self.profile.draw_s(self._rng_c[i]))
        self._busy_until = [0.0] * n
        self._late_slots = [0] * n
        self._outbox: list = []  # heap of (deliver at, seq, vehicle index, bytes)
        # the fault timeline (docs/stress.md): a killed daemon never runs again and its liveliness token goes
        # when its session's lease would run out; a frozen one neither receives nor runs until it resumes
        self._down: set[int] = set()  # indices of daemons not running now
        self._mav_cut: dict[int, float] = {}  # vehicle index -> when its MAVLink link comes back
        self._watch_until: dict[int, float] = {}
        self._killed: set[int] = set()
        self._pending_events = sorted(sc.timeline, key=lambda e: e.after_active_s)
        self._resume_at: dict[int, float] = {}
        self._lease_end: dict[int, float] = {}
        self.fault_log: list[dict] = []
        self._fault_alt: dict[int, dict] = {}
        self._seq = itertools.count()
        self.monitor = MissionMonitor(self.plan, n, list(range(n)), self.world.truth.pos_ned_m.copy(), 0.0,
                                      judge_on_estimate=on_estimate)
        self._mission = self.plan.to_wire(1, 0.0)
        self._next_pub = 0.0
        self._cmd_seq = 0
        self._hash = hashlib.sha256()
        self.ended: str | None = None

    # --- one control slot ------------------------------------------------------------------------
    def step(self) -> bool:
        """Advance one control period; False once the run is over."""
        prev, self.now_s = self.now_s, round(self.now_s + self.dt_s, 9)
        now, w = self.now_s, self.world
        while self._outbox and self._outbox[0][0] <= now:  # what ticks sent, at the instant it was sent
            t, _, i, data = heapq.heappop(self._outbox)
            w.advance(max(t, prev))
            if i not in self._mav_cut:
                w.receive(i, data, max(t, prev))
        w.advance(now)
        self._faults(now)
        for i, data in w.poll(now):
            if i not in self._down and i not in self._mav_cut:  # a stopped process reads nothing (a frozen one
                # loses what it would read); a cut link carries nothing
                self.sessions[i].receive(data, now)
        budget = self.dt_s if self.profile is not None else math.inf
        done_at = [now] * len(self.sessions)
        for i, (s, a) in enumerate(zip(self.sessions, self.agents)):
            if i in self._down:
                continue
            if now < self._busy_until[i] - 1e-9:
                self._late_slots[i] += 1
                continue
            before = s.on_time_ticks + s.fallback_ticks
            out = s.tick(now, a.clock(), a.neighbours.latest(), budget_s=budget)
            if s.on_time_ticks + s.fallback_ticks != before and s.last_setpoint is not None:
                done_at[i] = now + (s.last_setpoint.solve_s if self.profile is not None else 0.0)
            self._send(i, out, done_at[i])
        for i, a in enumerate(self.agents):
            if i in self._down or now < self._busy_until[i] - 1e-9:
                continue
            self._send(i, a.tick(now), done_at[i])
            for _ in a.session.take_events():
                pass  # the live daemon logs them; here the report counts what matters
            self._busy_until[i] = done_at[i]
        self._hash.update(np.ascontiguousarray(w.truth.pos_ned_m).tobytes())
        return self._monitor(now)

    def _link_up(self, sender: int, receiver: int) -> bool:
        """Whether the link sender -> receiver (vehicle ids) carries anything now: not across a partition, not
        beyond radio range (ground truth). The launcher's own messages (id 0) are never cut."""
        n = self.sc.agents
        if not (1 <= sender <= n and 1 <= receiver <= n):
            return True
        for _, side in self._cuts:
            if (sender in side) != (receiver in side):
                return False
        r = self.sc.network.range_m
        if r:
            p = self.world.truth.pos_ned_m
            return float(np.linalg.norm(p[sender - 1] - p[receiver - 1])) <= r
        return True

    def _faults(self, now: float) -> None:
        active = self.monitor.active_at
        while self._pending_events and active is not None and now >= active + self._pending_events[0].after_active_s:
            e = self._pending_events.pop(0)
            if e.event == "partition":
                self._cuts.append((now + e.duration_s, frozenset(e.side)))
                self.fault_log.append({"t_s": round(now, 3), "event": "partition", "side": list(e.side),
                                       "duration_s": e.duration_s})
                continue
            i = e.vehicle - 1
            alt = -float(self.world.truth.pos_ned_m[i][2])
            self._fault_alt[i] = {"start_alt_m": alt, "min_alt_m": alt, "touched_ground": False}
            self.fault_log.append({"t_s": round(now, 3), "event": e.event, "vehicle": e.vehicle,
                                   "duration_s": e.duration_s})
            if e.event in ("estimate-freeze", "estimate-jump"):
                ep = self.world.endpoints[i]
                if e.event == "estimate-freeze":
                    ep.freeze_estimate()
                else:
                    ep.est_bias_ned_m = ep.est_bias_ned_m + np.asarray(e.offset_m, float)
                self._watch_until[i] = math.inf  # it descends blind: its height is watched to the end
                continue
            if e.event == "clock-skew":
                self._clock_skew[i] += e.offset_s
                self.fault_log[-1]["offset_s"] = e.offset_s
                continue
            if e.event == "link-loss":
                self._mav_cut[i] = now + e.duration_s
                # the height it loses is watched through the cut and PX4's failover after it
                self._watch_until[i] = now + e.duration_s + LINK_LOSS_WATCH_S
                continue
            self._down.add(i)
            if e.event == "kill":
                self._killed.add(i)
                self._lease_end[i] = now + self.agents[i].cfg.transport.lease_ms / 1000.0
            else:
                self._resume_at[i] = now + e.duration_s
        for i, t in list(self._mav_cut.items()):
            if now >= t:
                del self._mav_cut[i]
                self.fault_log.append({"t_s": round(now, 3), "event": "link-back", "vehicle": i + 1})
        for cut in [c for c in self._cuts if now >= c[0]]:
            self._cuts.remove(cut)
            self.fault_log.append({"t_s": round(now, 3), "event": "heal", "side": sorted(cut[1])})
        for i, t in list(self._lease_end.items()):
            if now >= t:
                self.agents[i].close()  # its session's lease ran out: liveliness lost, subscriptions gone
                del self._lease_end[i]
        for i, t in list(self._resume_at.items()):
            if now >= t:
                self._down.discard(i)
                del self._resume_at[i]
                self.fault_log.append({"t_s": round(now, 3), "event": "resume", "vehicle": i + 1})
        for i, d in self._fault_alt.items():
            if i in self._down or now <= self._watch_until.get(i, -1.0):
                # what the vehicle does while its daemon is not running, or its link is cut
                d["min_alt_m"] = min(d["min_alt_m"], -float(self.world.truth.pos_ned_m[i][2]))
                d["touched_ground"] |= bool(self.world.truth.on_ground[i])

    def _send(self, i: int, packets: list[bytes], at_s: float) -> None:
        if i in self._mav_cut and at_s <= self._mav_cut[i]:
            return  # sent into a cut link
        if at_s <= self.now_s:
            for data in packets:
                self.world.receive(i, data, self.now_s)
            return
        for data in packets:
            heapq.heappush(self._outbox, (at_s, next(self._seq), i, data))

    def _monitor(self, now: float) -> bool:
        mon = self.monitor
        if now >= self._next_pub:
            self._next_pub = now + 1.0
            if not mon.mission_everywhere:
                self.bus.publish(keys.key(SWARM, "mission", 0), encode(self._mission))
        for key, payload in self.status_sub.drain():
            try:
                st = decode(payload, expected=Status, key_id=keys.parse(key)[2])
            except (WireError, ValueError):
                continue
            mon.on_status(st.vehicle_id, {"state": st.state, **st.info})
        if self.beacon_sub is not None:
            for key, payload in self.beacon_sub.drain():
                try:
                    b = decode(payload, expected=Beacon, key_id=keys.parse(key)[2])
                except (WireError, ValueError):
                    continue
                mon.on_estimate(b.vehicle_id, b.pos_ned_m)
        mon.on_truth(list(enumerate(self.world.truth.pos_ned_m)))
        step = mon.step(now, agents_exited=len(self._killed))
        if step.ended:
            self.ended = step.ended
        if step.send_land:
            self._cmd_seq += 1
            for i in range(self.sc.agents):
                self.bus.publish(keys.key(SWARM, "cmd", 0),
                                 encode(Command(i + 1, self._cmd_seq, now, "land", "stress")))
        return not step.stop

    def run(self, progress=None) -> dict:
        t0 = time.perf_counter()
        hard_stop = 60.0 + self.plan.time_limit_s + 30.0 + 45.0  # the monitor's deadline, then its landing
        next_progress = 5.0
        while self.now_s < hard_stop and self.step():
            if progress is not None and self.now_s >= next_progress:
                next_progress += 5.0
                progress(self.now_s)
        return self.result(time.perf_counter() - t0)

    def result(self, wall_s: float) -> dict:
        mon, sc = self.monitor, self.sc
        cov = mon.coverage()
        ct = None
        if cov["covered_at"] is not None and cov["active_at"] is not None:
            ct = round(cov["covered_at"] - cov["active_at"], 3)
        sep = self.world.summary()["separation"]
        ctrl = [s.ctrl.stats for s in self.sessions]
        ticks = sum(c["ticks"] for c in ctrl)
        plans = [a.planner.stats for a in self.agents]
        return {
            "task": self.task, "delay_total_s": self.delay_total_s, "seed": self.seed, "agents": sc.agents,
            "coverage_time_s": ct, "all_covered": ct is not None,
            # docs/design.md §6: a run that never covers enters means as the time limit
            "coverage_time_entered_s": ct if ct is not None else sc.time_limit_s,
            "end_reason": cov["end_reason"] or "harness stop", "mission_active_s": cov["active_at"],
            "truth_goal_distance_max_m": cov["truth_goal_distance_max_m"],
            "uncovered_at_end": cov["uncovered_at_end"],
            "min_separation_m": sep.get("min_distance_m"), "violation_steps": sep.get("violation_steps"),
            # which pair came closest and when (simulated seconds from the start), to find the encounter
            "min_separation_vehicles": [i + 1 for i in sep.get("min_pair", [])] if sep.get("min_distance_m") else None,
            "min_separation_t_s": sep.get("min_time_s"),
            "physics_steps": sep.get("steps"),
            "fallback_ticks_pct": round(100.0 * sum(c["fallback_ticks"] for c in ctrl) / max(ticks, 1), 3),
            "overruns": sum(c["overruns"] for c in ctrl), "late_slots": sum(self._late_slots),
            "faults": sum(c["faults"] for c in ctrl),
            "planner_rounds_median": float(np.median([p.rounds for p in plans])) if plans else None,
            "phases_at_end": [s.phase.value for s in self.sessions],
            "sim_time_s": round(self.now_s, 3), "wall_s": round(wall_s, 2),
            "speed_x_real_time": round(self.now_s / wall_s, 2) if wall_s > 0 else math.inf,
            "faults_injected": self.fault_log,
            # what the network model did to messages between drones (transport.impair)
            "messages_lost": sum(b.dropped for b in self.links), "messages_cut": sum(b.cut for b in self.links),
            "messages_duplicated": sum(b.duplicated for b in self.links),
            # how often silent neighbours stopped a vehicle (agent.silence)
            "silence_holds": sum(a.silence_holds for a in self.agents),
            "fault_height_loss_m": {str(i + 1): round(d["start_alt_m"] - d["min_alt_m"], 3)
                                    for i, d in self._fault_alt.items()},
            "fault_touched_ground": [i + 1 for i, d in self._fault_alt.items() if d["touched_ground"]],
            "max_touchdown_mps": round(float(np.max(self.world.max_touchdown_speed_mps)), 3),
            "fault_touchdown_mps": {str(i + 1): round(float(self.world.max_touchdown_speed_mps[i]), 3)
                                    for i in self._fault_alt},
            "compute": self.profile.name if self.profile is not None else "zero",
            "trajectory_sha256": self._hash.hexdigest(),
        }


# an insider is a real process on the swarm's Zenoh, a hang needs a watchdog that restarts processes: the harness
# has neither
LIVE_ONLY_EVENTS = ("insider", "hang", "session-restart")


def check_harness(sc: Scenario) -> None:
    """Refuse, in one line, what the lockstep harness cannot do."""
    from agent.configtree import ConfigError

    for k, e in enumerate(sc.timeline):
        if e.event in LIVE_ONLY_EVENTS:
            raise ConfigError(f"scenario.timeline[{k}].event: {e.event!r} is live-only (real processes, a real "
                              "watchdog): run it with swarmd stress --live")


def run_one(sc: Scenario, task: str, delay_total_s: float, seed: int, progress=None) -> dict:
    check_harness(sc)
    return LockstepSwarm(sc, task, delay_total_s, seed).run(progress)
