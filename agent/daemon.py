"""``swarmd agent``: one asyncio daemon per drone (docs/design.md §1, §9).

Composition: the PX4 link and the ECBF-NMPC loop (``flight``, driven by VehicleRunner at
``control.rate_hz``), pose beacons and liveliness, the planner (GATP rounds or the
assignment baseline) every planning period, the mission (from Zenoh, re-published so a
late joiner gets it), swarm-clock ping/pong, commands and the status key. Everything runs
in the control loop's ``on_tick`` hook or between ticks; nothing here blocks.

Lifecycle: boot -> link up -> preflight -> ready -> (mission received, clock bound and
battery fine) takeoff -> mission -> hold or land. SIGTERM/SIGINT land under control while
beaconing, then exit. A vehicle already flying at start is observe-only.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent.beacons import BeaconNeighbourSource, BeaconPublisher
from agent.clock import ClockOffsetEstimator, SkewVerdict
from agent.config import AgentConfig
from agent.mission import COVERAGE_M, MissionError, MissionPlan, MissionProgress
from agent.notify import Notifier
from agent.planner import OFF_LOOP_POLL_S, OffLoopPlanner
from agent.security import Authority, DenyListInbox
from agent.silence import fresh_ids, silence_hold
from agent.terminal import take_near_goal
from flight.controller import FlightController
from flight.ladder import Rung
from flight.lifecycle import FlightLifecycle, flight_report, run_lifecycle
from flight.link import Px4Link
from flight.neighbours import NeighbourMode
from flight.runner import VehicleRunner
from flight.vehicle import FlightSession, Phase
from transport import keys
from transport.wire import MAX_PATH, Command, Debug, Mission, Ping, Pong, Status, WireError, decode, encode

log = logging.getLogger("swarmd.agent")
BEACON_FRESH_S = 1.0
MISSION_REPUBLISH_S = 1.0
TELEMETRY_LOG_S = 10.0  # the planner's Table I in the log this often
IDLE_MIN_S = 0.0005  # the shortest timer between control ticks (no spinning on a due event)


@dataclass
class AgentReport:
    events: list = field(default_factory=list)
    refusal: str | None = None
    mission_id: str | None = None
    outcome: str | None = None
    stages: list = field(default_factory=list)
    takeoff_s: float | None = None


class Agent:
    """The daemon's decisions, called once per control tick with both clocks (no I/O of its own:
    the backend it publishes to is injected)."""

    def __init__(self, cfg: AgentConfig, backend, session: FlightSession, planner, *, swarm_clock,
                 authority: Authority | None = None) -> None:
        self.cfg = cfg
        self.backend = backend
        self.session = session
        self.planner = planner
        self.clock = swarm_clock
        sw, vid = cfg.swarm, cfg.id
        # who may task and stop it (docs/security.md)
        self.authority = authority if authority is not None else Authority(cfg.security, sw, vid)
        self.beacons = BeaconPublisher(backend, sw, vid)
        self.offsets = ClockOffsetEstimator(vid)
        self.neighbours = BeaconNeighbourSource(backend, sw, vid, clock_bound_s=lambda: self._clock_bound,
                                                skew=lambda: self.skew)
        self._clock_bound = 0.0
        self.skew = SkewVerdict()  # whose clock is off in flight (agent.clock): this one's, or some peers'
        self.clock_skewed = False  # this daemon's: it flies non-cooperative (FALLBACK), or lands beyond the limit
        self._skewed_peers: frozenset[int] = frozenset()
        self._token = backend.declare_token(keys.key(sw, "alive", vid))
        self._subs = {name: backend.subscribe(keys.all_of(sw, name), capacity=cap)
                      for name, cap in (("mission", 16), ("cmd", 64))}
        # deny lists pushed over the swarm: taken only where a [security] revoked file keeps the newest
        self.deny_lists = DenyListInbox(cfg.security, sw, vid, self.authority.rejected) if cfg.security.revoked \
            else None
        if self.deny_lists is not None:
            self._subs["revoked"] = backend.subscribe(keys.all_of(sw, "revoked"), capacity=8)
        # the clock exchange runs on the transport's thread: a ping is answered and a pong stamped on
        # arrival, not at the next control tick (that would add up to a tick to every round trip)
        # pings and pongs are keyed by their *addressee*, so each daemon hears only its own
        # (a full mesh of ten would otherwise wake every daemon's transport thread 180 times a second)
        self._pongs: deque = deque(maxlen=1024)
        self._subs["ping"] = backend.subscribe_callback(keys.key(sw, "ping", vid), self._on_ping)
        self._subs["pong"] = backend.subscribe_callback(keys.key(sw, "pong", vid), self._on_pong)
        self._live = backend.liveliness(keys.all_of(sw, "alive"))
        self._left: set[int] = set()  # vehicles whose liveliness went (back when it returns: a healed partition)
        self.silence_hold: str | None = None  # why silent neighbours hold this vehicle (agent.silence), or None
        self.silence_holds = 0
        self.report = AgentReport()
        self.plan: MissionPlan | None = None
        self._plan_at_s = -math.inf  # when this mission arrived (local clock)
        self._mission_rec: Mission | None = None
        self.progress: MissionProgress | None = None
        self.mission_done = False
        self.held_by_command = False
        self.join_failed: list[int] = []  # the mission's vehicles never heard when the join timeout landed us
        self._next = {"beacon": 0.0, "status": 0.0, "ping": 0.0, "mission": 0.0, "telemetry": TELEMETRY_LOG_S,
                      "debug": 0.0}
        self._seq = {"status": 0, "mission": 0, "debug": 0}
        self.subgoal_ne_m: np.ndarray | None = None  # the last subgoal flown (the viewer's debug topic)
        self._last_refusal: str | None = None
        self._cmd_seen: dict[str, int] = {}
        self.last_command: str = ""
        self.healthy = False
        self._pending: list[bytes] = []  # MAVLink bytes from commands, sent with the next tick

    # --- helpers ----------------------------------------------------------------------------
    def _event(self, now_s: float, kind: str, text: str, *, logged: bool = False) -> None:
        self.report.events.append({"t_s": round(now_s, 3), "kind": kind, "text": text})
        if not logged:
            log.info("agent %d: %s: %s", self.cfg.id, kind, text)

    def peers_ne(self, t_sw: float) -> dict[int, np.ndarray]:
        return {j: np.asarray(s.pos_ned_m[:2]) for j, s in self.neighbours.latest().items()
                if t_sw - s.stamp_s <= BEACON_FRESH_S}

    def own_ne(self) -> np.ndarray:
        return np.asarray(self.session.state.pos_ned_m[:2], dtype=float)

    def altitude_m(self, pos_ned_m) -> float:
        """Height above this vehicle's own estimated take-off ground (what it flies the mission altitude on)."""
        return float((self.session.ground_z_ned_m or 0.0) - pos_ned_m[2])

    def robots_nea(self, t_sw: float) -> np.ndarray:
        """This vehicle and its fresh neighbours as (north, east, height above own take-off ground), the
        coverage rule's input (agent.mission.covered); a neighbour that sends no height is nan: it covers
        nothing."""
        own = self.session.state.pos_ned_m
        rows = [(own[0], own[1], self.altitude_m(own))]
        for j, s in self.neighbours.latest().items():
            if t_sw - s.stamp_s <= BEACON_FRESH_S:
                alt = self.neighbours.altitude_m(j)
                rows.append((s.pos_ned_m[0], s.pos_ned_m[1], math.nan if alt is None else alt))
        return np.array(rows, dtype=float)

    # --- inputs from the transport ------------------------------------------------------------------
    def _on_ping(self, key: str, payload: bytes) -> None:  # transport thread
        t2 = self.clock()
        try:
            p = decode(payload, expected=Ping)
        except WireError:
            return
        if p.target_id == self.cfg.id:
            pong = ClockOffsetEstimator.answer(self.cfg.id, p, t2, self.clock())
            self.backend.publish(keys.key(self.cfg.swarm, "pong", p.vehicle_id), encode(pong))

    def _on_pong(self, key: str, payload: bytes) -> None:  # transport thread
        t4 = self.clock()
        try:
            self._pongs.append((decode(payload, expected=Pong), t4))  # the estimator checks it is ours
        except WireError:
            pass

    def _drain(self, now_s: float, t_sw: float) -> None:
        self.neighbours.poll(t_sw)
        for key, kind in self._live.drain():
            try:
                vid = int(keys.parse(key)[2])
            except ValueError:
                continue
            if vid != self.cfg.id and kind == b"put" and vid in self._left:
                self._left.discard(vid)
                self._event(now_s, "neighbour", f"vehicle {vid} back (liveliness)")
            elif vid != self.cfg.id and kind == b"delete":
                self._left.add(vid)
                # docs/design.md §9: a vehicle whose daemon is gone may still be in the air (PX4 holding it):
                # its last beacon stays an obstacle (predicted braking, growing radius) unless it said "down"
                last = self.neighbours.latest().get(vid)
                down = last is not None and last.mode is NeighbourMode.DOWN
                self._event(now_s, "neighbour", f"vehicle {vid} left (liveliness): "
                            + ("it was down; kept as a ground obstacle" if down else
                               "kept as an obstacle until it is known to be down"))
        while self._pongs:
            self.offsets.on_pong(*self._pongs.popleft())
        self.skew = self.offsets.skew(self.clock(), self.cfg.safety.clock_offset_limit_s)
        self._clock_bound = self.skew.bound_s
        for _key, payload in self._subs["mission"].drain():
            try:
                m = decode(payload, expected=Mission)
                plan = MissionPlan.from_wire(m)
            except (WireError, ValueError, MissionError) as e:
                self._event(now_s, "refused", f"mission rejected: {e}")
                continue
            if self._mission_rec is None or (m.mission_id != self._mission_rec.mission_id
                                             and m.stamp_s > self._mission_rec.stamp_s):
                if self.authority.admit(m, t_sw) is not None:
                    continue  # not from an operator of this swarm (counted and logged)
                self._mission_rec, self.plan = m, plan
                self._plan_at_s = now_s
                self.progress, self.mission_done = None, False
                # the last mission's outcome is not this one's (a status said "complete" for a zone mission 1 s
                # old, because the circle before it had completed); each mission's outcome stays in the events
                self.report.mission_id, self.report.outcome, self.report.stages = m.mission_id, None, []
                self._event(now_s, "mission", f"mission {m.mission_id!r}: {m.task}, {len(m.goals_ne_m)} goals, "
                            f"{len(plan.stages)} stage(s), limit {m.time_limit_s:g} s")
        for _key, payload in self._subs["cmd"].drain():
            try:
                c = decode(payload, expected=Command)
            except (WireError, ValueError):
                continue
            about_other = c.command == "clear"  # every daemon hears a clear; its target is the vehicle cleared
            if (not about_other and c.target_id not in (-1, self.cfg.id)) or self._cmd_seen.get(c.sender, -1) >= c.seq:
                continue  # not ours, or a repeat (commands are idempotent and re-sent)
            if self.authority.admit(c, t_sw) is not None:
                continue  # unsigned, forged, replayed or stale (counted and logged)
            self._cmd_seen[c.sender] = c.seq
            self.command(now_s, c.command, c.sender, target_id=c.target_id)
        if self.deny_lists is not None:
            for _key, payload in self._subs["revoked"].drain():
                was = self.deny_lists.pending
                ack = self.deny_lists.offer(payload, now_s)
                if ack is not None:
                    self.last_command = ack[:64]  # what `swarmd command deny-list` waits for
                    if self.deny_lists.pending is not was:
                        self._event(now_s, "deny_list", f"{ack}: revokes "
                                    f"{', '.join(self.deny_lists.pending.names) or 'nobody'}; taking it (reload)")

    # --- commands (Zenoh, signals) -------------------------------------------------------------------
    def command(self, now_s: float, cmd: str, sender: str = "local", *, target_id: int = -1) -> list[bytes]:
        self.last_command = f"{cmd} from {sender}"[:64]
        self._event(now_s, "command", self.last_command)
        out: list[bytes] = []
        if cmd == "clear":
            self._clear(now_s, target_id, sender)
        elif cmd == "hold":
            self.held_by_command = True
            self.session.hold(now_s)
        elif cmd == "land":
            self.held_by_command = True
            out = self.session.land(now_s)
        elif cmd == "estop":
            self.held_by_command = True
            out = self.session.estop(now_s)
        self._pending += out
        return out

    def _clear(self, now_s: float, vehicle_id: int, sender: str) -> None:
        """An operator says ``vehicle_id`` is down (docs/design.md §9): it stops being an obstacle here, so the
        goals it blocked can be covered and its silence holds nobody, until a newer beacon of its own."""
        if vehicle_id == -1:
            self._event(now_s, "refused", f"clear from {sender}: it names no vehicle")
        elif vehicle_id == self.cfg.id:
            self._event(now_s, "refused", f"clear from {sender} names this vehicle, which is running: ignored")
        elif self.neighbours.clear(vehicle_id, self.clock()):
            self._event(now_s, "neighbour", f"vehicle {vehicle_id} cleared as down by {sender}: no longer an obstacle")
        else:
            self._event(now_s, "neighbour", f"vehicle {vehicle_id} cleared by {sender}, but it was not known here")

    # --- the tick ------------------------------------------------------------------------------------
    def tick(self, now_s: float) -> list[bytes]:
        t_sw = self.clock()
        prof = self.session.prof  # flight/profile.py: swarmd bench tick's stages
        self._drain(now_s, t_sw)
        prof.mark("swarm_in")
        s = self.session
        st = s.state
        out, self._pending = self._pending, []
        if now_s >= self._next["beacon"]:
            self._next["beacon"] = now_s + 1.0 / self.cfg.transport.beacon_hz
            # docs/design.md §9: a vehicle that may be in the air beacons in every state, with its mode flag; a stale
            # estimate goes out stamped with its own age, so the neighbours' margins grow with it
            stamp_s, pos_ned_m, vel_ned_mps = s.beacon_state()  # after a position fault: its last good sample
            age_s = now_s - stamp_s
            if math.isfinite(age_s) and (s.state_fresh(now_s) or st.armed):
                mode = s.neighbour_mode()
                if (self.silence_hold or self.clock_skewed) and mode is NeighbourMode.MISSION:
                    # it may not see a neighbour, or its clock is off: the others take full responsibility
                    mode = NeighbourMode.FALLBACK
                self.beacons.publish(t_sw - max(0.0, age_s), pos_ned_m, vel_ned_mps, mode,
                                     fresh_ids(self.neighbours.received_s(), t_sw, self._stale_s),
                                     self.altitude_m(pos_ned_m))
                prof.mark("beacon_out")
        if now_s >= self._next["ping"]:
            self._next["ping"] = now_s + 1.0 / self.cfg.transport.ping_hz
            for j in self.neighbours.latest():
                self.backend.publish(keys.key(self.cfg.swarm, "ping", j), encode(self.offsets.ping(j, t_sw)))
        if self._mission_rec is not None and now_s >= self._next["mission"]:
            self._next["mission"] = now_s + MISSION_REPUBLISH_S
            self.backend.publish(keys.key(self.cfg.swarm, "mission", self.cfg.id), encode(self._mission_rec))
        self._check_silence(now_s, t_sw)
        if s.phase is Phase.READY and self.plan is not None and not self.mission_done and not self.held_by_command:
            out += self._maybe_take_off(now_s, t_sw)
        prof.mark("daemon_hook")
        self._maybe_plan(now_s, t_sw)
        prof.mark("planner")
        if s.flying and not self.held_by_command and st.battery_remaining_pct == st.battery_remaining_pct \
                and st.battery_remaining_pct < self.cfg.safety.battery_land_pct:
            self._event(now_s, "battery", f"battery {st.battery_remaining_pct:.0f} % below "
                        f"{self.cfg.safety.battery_land_pct:g} %: leaving the mission to land")
            self.held_by_command = True
            out += s.land(now_s)
        out += self._check_join(now_s)
        out += self._check_skew(now_s)
        self.healthy = self._healthy(now_s)
        if now_s >= self._next["status"]:
            self._next["status"] = now_s + 1.0 / self.cfg.transport.status_hz
            self._publish_status(t_sw)
        if self.cfg.transport.debug_hz and now_s >= self._next["debug"]:
            self._next["debug"] = now_s + 1.0 / self.cfg.transport.debug_hz
            self._publish_debug(t_sw)
        if now_s >= self._next["telemetry"]:
            self._next["telemetry"] = now_s + TELEMETRY_LOG_S
            if self.planner.stats.rounds:
                log.info("agent %d: planner: %s", self.cfg.id, self.planner.stats.log_line())
        return out

    @property
    def _stale_s(self) -> float:
        return self.session.ctrl.cfg.neighbour_stale_s  # the age at which the controller calls a neighbour lost

    def _check_silence(self, now_s: float, t_sw: float) -> None:
        """agent.silence: silent neighbours that may be flying on stop this vehicle until they are heard again."""
        s = self.session
        why = silence_hold(self.neighbours.latest(), self.neighbours.received_s(), self.neighbours.heard_by, t_sw,
                           self._stale_s) \
            if s.flying else None
        if why and not self.silence_hold:
            self.silence_holds += 1
            self._event(now_s, "silence", f"holding: {why}")
            s.hold(now_s)
        elif not why and self.silence_hold:
            self._event(now_s, "silence", "every silent neighbour heard again (or known down): mission resumed")
        self.silence_hold = why

    def missing_vehicles(self) -> list[int]:
        """The mission's vehicles this daemon has never heard a beacon from."""
        if self.plan is None or not self.plan.vehicles:
            return []
        heard = set(self.neighbours.latest()) | {self.cfg.id}
        return [v for v in self.plan.vehicles if v not in heard]

    def _check_join(self, now_s: float) -> list[bytes]:
        """docs/deploy.md#joining-before-flying: airborne join_timeout_s without ever hearing a vehicle the
        mission names, this one lands: it cannot keep clear of a vehicle it has no beacon from."""
        t_off = self.report.takeoff_s
        if (self.join_failed or t_off is None or not self.session.flying or self.held_by_command
                or now_s - t_off < self.cfg.safety.join_timeout_s):
            return []
        missing = self.missing_vehicles()
        if not missing:
            return []
        self.join_failed = missing
        self._event(now_s, "join", f"vehicles {','.join(map(str, missing))} of mission {self.plan.mission_id!r} "
                    f"never heard {self.cfg.safety.join_timeout_s:g} s after take-off: landing")
        self.held_by_command = True
        return self.session.land(now_s)

    def _check_skew(self, now_s: float) -> list[bytes]:
        """docs/faults.md scenario 11: a clock found off in flight. This daemon's: it flies non-cooperative (its
        beacons say FALLBACK, so the others take full responsibility), and beyond safety.clock_skew_land_s it leaves
        the mission and lands. A peer's: its beacons are read on this clock and it gets full responsibility
        (agent.beacons)."""
        v, s, lim = self.skew, self.session, self.cfg.safety
        if v.own_offset_s is not None and not self.clock_skewed:
            self._event(now_s, "clock", f"this daemon's swarm clock is {1e3 * v.own_offset_s:+.0f} ms off its "
                        f"{len(v.offsets_s or {})} peers' (limit {1e3 * lim.clock_offset_limit_s:.0f} ms): flying "
                        "non-cooperative, the others take full responsibility")
        elif v.own_offset_s is None and self.clock_skewed:
            self._event(now_s, "clock", "this daemon's swarm clock is back within the limit")
        self.clock_skewed = v.own_offset_s is not None
        for j in sorted(v.skewed_peers - self._skewed_peers):
            self._event(now_s, "clock", f"vehicle {j}'s swarm clock is {1e3 * (v.offsets_s or {}).get(j, 0.0):+.0f} "
                        "ms off this one's: its beacons read on this clock, full responsibility toward it")
        self._skewed_peers = v.skewed_peers
        if self.clock_skewed and abs(v.own_offset_s) > lim.clock_skew_land_s and s.flying \
                and not self.held_by_command:
            self._event(now_s, "clock", f"swarm clock {1e3 * v.own_offset_s:+.0f} ms off, beyond "
                        f"{1e3 * lim.clock_skew_land_s:.0f} ms: leaving the mission to land")
            self.held_by_command = True
            return s.land(now_s)
        return []

    def _healthy(self, now_s: float) -> bool:
        """The watchdog's question: is the control loop doing its job?"""
        s = self.session
        if not s.state_fresh(now_s) or s.phase in (Phase.PREFLIGHT_FAILED,):
            return False
        sp = s.last_setpoint
        if s.flying and sp is not None and sp.rung in (Rung.HOLD,):
            return False
        return True

    def _refuse(self, now_s: float, why: str) -> None:
        self.report.refusal = why
        if why != self._last_refusal:
            self._last_refusal = why
            self._event(now_s, "refused", f"takeoff refused: {why}")

    def _maybe_take_off(self, now_s: float, t_sw: float) -> list[bytes]:
        st = self.session.state
        peers = self.neighbours.latest()
        sampled = self.offsets.offsets(t_sw)
        if any(j not in sampled for j in peers):
            return []  # wait for a clock sample from every neighbour seen (a ping period)
        if self.missing_vehicles() and now_s - self._plan_at_s < self.cfg.safety.join_wait_s:
            return []  # a vehicle the mission names is not heard yet: its clock cannot be checked
        ok, why = self.offsets.takeoff_allowed(t_sw, self.cfg.safety.clock_offset_limit_s)
        if not ok:
            self._refuse(now_s, why)
            return []
        if st.battery_remaining_pct == st.battery_remaining_pct and \
                st.battery_remaining_pct < self.cfg.safety.battery_land_pct:
            self._refuse(now_s, f"battery {st.battery_remaining_pct:.0f} % below "
                         f"{self.cfg.safety.battery_land_pct:g} %")
            return []
        alt = self.plan.altitude_m
        if self.session.takeoff(now_s, alt):
            self.report.refusal = None
            self.report.takeoff_s = now_s
            self._event(now_s, "mission", f"taking off to {alt:g} m ({why})")
        return []

    def _can_plan(self, now_s: float) -> bool:
        return self.plan is not None and not self.mission_done and self.session.state_fresh(now_s)

    def _maybe_plan(self, now_s: float, t_sw: float) -> None:
        if self._can_plan(now_s):
            self._plan_and_fly(now_s, t_sw)

    async def idle(self, until_s: float) -> None:
        """Between control ticks: sleep until ``until_s`` (local monotonic), but serve the planner
        whenever it has work first (an embedding arrived, a round boundary, a layer deadline), so a
        GATP layer waits for its neighbours, not for the next tick (docs/transport.md). A daemon
        that is not planning (no mission, mission over, no state) just sleeps: what arrives waits."""
        now = time.monotonic()
        inbox = self.planner.inbox
        if not self._can_plan(now):
            await asyncio.sleep(max(0.0, until_s - now))
            return
        if getattr(self.planner, "busy", False):  # its worker is still on the last tick (OffLoopPlanner)
            await asyncio.sleep(max(0.0, min(until_s, now + OFF_LOOP_POLL_S) - now))
            return
        # never a timer in the past: a due event is served now and the next wait is a real one
        wake_s = min(until_s, max(self.planner.next_event_s(now, self.clock()), now + IDLE_MIN_S))
        if inbox is None:
            await asyncio.sleep(wake_s - now)
            arrived = False
        else:
            arrived = await inbox.wait(wake_s - now)
        now = time.monotonic()
        if (arrived or now >= wake_s) and now < until_s:
            self._maybe_plan(now, self.clock())

    def _plan_and_fly(self, now_s: float, t_sw: float) -> None:
        """Plan in every phase once a mission is known (docs/design.md §9: an observe-only or climbing
        daemon still takes part in the rounds its neighbours wait for); fly the subgoal only when
        flying the mission, and count mission progress from the moment this vehicle is flying."""
        peers = self.peers_ne(t_sw)
        own = self.own_ne()
        goals = (self.progress or MissionProgress(self.plan, t_sw)).goals_ne_m
        sub = self.planner.tick(now_s, t_sw, own, peers, goals)
        pc = self.cfg.planner
        if sub is not None and pc.kind == "gatp" and pc.terminal_radius_m > 0:
            sub = take_near_goal(own, sub, peers, goals, pc.terminal_radius_m, pc.terminal_stall_m, COVERAGE_M)
        if self.session.phase is not Phase.FLYING or self.held_by_command:
            return
        if self.progress is None:
            self.progress = MissionProgress(self.plan, t_sw)
        if sub is not None and not self.silence_hold:  # held by silent neighbours: no subgoal, the clock runs on
            ground = self.session.ground_z_ned_m or 0.0
            lo, hi = np.array(self.cfg.area_ne_m[:2]), np.array(self.cfg.area_ne_m[2:])
            clipped = np.clip(sub, lo, hi)
            if np.linalg.norm(clipped - sub) > 1e-6:
                self._event(now_s, "subgoal", f"subgoal {sub.round(2).tolist()} clipped to the mission area")
            self.session.goto(now_s, np.array([clipped[0], clipped[1], ground - self.plan.altitude_m]))
            self.subgoal_ne_m = clipped
        text = self.progress.update(t_sw, self.robots_nea(t_sw))
        if text:
            self._event(now_s, "mission", text)
        if self.progress.outcome:
            self.mission_done = True
            self.report.outcome = self.progress.outcome
            self.report.stages = self.progress.stage_results
            if self.cfg.safety.mission_end == "land":
                self._pending += self.session.land(now_s)
            else:
                self._hold_at_end(now_s, own)

    def _hold_at_end(self, now_s: float, own_ne_m: np.ndarray) -> None:
        """Hold where the mission left this vehicle: on the goal it covers, so the formation stays formed
        (a braking stop a few cm past the coverage radius left two goals 0.21 and 0.30 m off in 3-D on a CI
        run, though every daemon had judged them covered), else where it can stop."""
        goals = self.progress.goals_ne_m
        k = int(np.argmin(np.linalg.norm(goals - own_ne_m, axis=1))) if len(goals) else -1
        if self.progress.outcome == "complete" and k >= 0 and np.linalg.norm(goals[k] - own_ne_m) < COVERAGE_M:
            ground = self.session.ground_z_ned_m or 0.0
            self.session.goto(now_s, np.array([goals[k, 0], goals[k, 1], ground - self.plan.altitude_m]))
        else:
            self.session.hold(now_s)

    def _publish_status(self, t_sw: float) -> None:
        s = self.session
        st = s.state
        sp = s.last_setpoint
        # 32 items: transport.wire.MAX_INFO_ITEMS. One more and every receiver refuses the whole status (the launch
        # monitor, `swarmd status`, the tests' rigs): the daemon tests then fail waiting for a phase
        info = {"phase": s.phase.value, "rung": sp.rung.value if sp else "-", "mode": int(s.neighbour_mode()),
                "n_m": round(float(st.pos_ned_m[0]), 3), "e_m": round(float(st.pos_ned_m[1]), 3),
                "alt_m": round(self.altitude_m(st.pos_ned_m), 3),
                "battery_pct": float(st.battery_remaining_pct) if st.battery_remaining_pct == st.battery_remaining_pct
                else -1.0,
                "clock_bound_ms": round(1e3 * self._clock_bound, 2), "neighbours": len(self.neighbours.latest()),
                "mission": (self.report.mission_id or "")[:64], "outcome": self.report.outcome or "",
                "stage": self.progress.stage if self.progress else -1, "healthy": self.healthy,
                "planner": self.planner.kind, "rounds": self.planner.stats.rounds, **self.planner.stats.status_info(),
                "last_command": self.last_command, "refusal": (self.report.refusal or "")[:64],
                # a landing that will not finish shows here (stage on_ground, still armed), and faults with cause
                "armed": bool(st.armed), "land_stage": s.landing_stage.value if s.landing_stage else "",
                "faults": s.fault_ticks, "last_fault": s.last_fault[:64],
                "position_fault": s.position_fault is not None,
                "missing": ",".join(map(str, self.missing_vehicles()))[:64],
                # why its beacons say FALLBACK (the others take full responsibility): held by silent neighbours, or
                # its own clock off in flight; "" while it cooperates
                "noncoop": "silence" if self.silence_hold else "clock" if self.clock_skewed else "",
                "secured": self.authority.secured,
                "refused_ops": sum(self.authority.rejected.counts.values())}
        self._seq["status"] += 1
        self.backend.publish(keys.key(self.cfg.swarm, "status", self.cfg.id),
                             encode(Status(self.cfg.id, self._seq["status"], t_sw, s.phase.value, info)))

    def debug_record(self, t_sw: float) -> Debug:
        """What this vehicle flies towards and plans: the viewer's debug record, and its own view's."""
        last = self.session.ctrl.last if self.session.flying else None
        path = last.x_traj[:MAX_PATH, :3] if last is not None and last.ok else np.zeros((0, 3))
        if not np.all(np.isfinite(path)):
            path = np.zeros((0, 3))
        sub = None if self.subgoal_ne_m is None else (float(self.subgoal_ne_m[0]), float(self.subgoal_ne_m[1]))
        return Debug(self.cfg.id, self._seq["debug"], t_sw, sub, path, tuple(self.planner.last_neighbours),
                     round(1e3 * last.solve_s, 3) if last is not None else -1.0)

    def _publish_debug(self, t_sw: float) -> None:
        """After the control tick (docs/viewing.md)."""
        self._seq["debug"] += 1
        self.backend.publish(keys.key(self.cfg.swarm, "debug", self.cfg.id), encode(self.debug_record(t_sw)))

    def view_state(self, t_sw: float):
        """This drone's own view (``swarmd agent --foxglove``): itself on its estimate, its neighbours on their
        beacons (rows of vehicles not heard are nan), its plan, the goals as it judges them."""
        from agent.mission import covered
        from agent.view import ViewState

        nb = self.neighbours.latest()
        n = max([self.cfg.id, *nb])
        pos = np.full((n, 3), np.nan)
        pos[self.cfg.id - 1] = self.session.state.pos_ned_m
        phases = {self.cfg.id: self.session.phase.value}
        for j, st in nb.items():
            pos[j - 1] = st.pos_ned_m
            phases[j] = st.mode.name.lower().replace("_", "-")
        plan = self.plan
        goals = (self.progress.goals_ne_m if self.progress else plan.stages[0].goals_ne_m) if plan else np.zeros((0, 2))
        alt = plan.altitude_m if plan else self.cfg.altitude_m
        cov = covered(goals, self.robots_nea(t_sw), alt) if len(goals) else np.zeros(0, bool)
        info = self.planner.stats.status_info()
        safety = self.session.ctrl.cfg.safety
        return ViewState(pos, phases, goals, cov, alt, safety.d_safe_m, self.session.ctrl.ecbf.d_eff_m,
                         {self.cfg.id: self.debug_record(t_sw)},
                         {self.cfg.id: {"comm_ms_p50": info["comm_ms_p50"], "round_ms_p50": info["round_ms_p50"]}})

    def close(self) -> None:
        self._token.undeclare()
        for sub in self._subs.values():
            sub.close()
        self._live.close()
        self.planner.close()


# --- wiring --------------------------------------------------------------------------------------------
def make_planner(cfg: AgentConfig, backend):
    from agent.planner import GatpPlanner, HungarianPlanner

    pc = cfg.planner
    if pc.kind == "hungarian":
        return HungarianPlanner(cfg.id, pc.period_s, pc.spatial_horizon_m)
    from agent.gatp import GatpRuntime, shipped_bundle

    bundle = Path(pc.bundle) if pc.bundle else shipped_bundle()
    if bundle is None:
        raise ValueError("planner.kind = 'gatp' needs planner.bundle: no trained GATP bundle is shipped yet "
                         "(docs/planner.md); train one with `swarmd train` or use planner.kind = 'hungarian'")
    rt = GatpRuntime.load(bundle)
    rt.warm_up()
    if pc.inject_inference_delay_s > 0:
        from agent.planner import SlowedInference

        log.warning("agent %d: fault injection: every GATP inference %.0f ms slower", cfg.id,
                    1e3 * pc.inject_inference_delay_s)
        rt = SlowedInference(rt, pc.inject_inference_delay_s)
    return GatpPlanner(backend, cfg.swarm, cfg.id, rt, pc.rounds, pc.spatial_horizon_m, wake=pc.wake)


@dataclass
class DaemonTransport:
    """The daemon's Zenoh: ``backend`` is what its parts use (behind the impairment and the revocation gate);
    ``session`` can be restarted in flight with the [security] files read again (SIGHUP: ``reload``)."""

    backend: object
    session: object  # transport.backend.Resumable
    revoked: set[int]  # the gate's revoked vehicles, updated in place on a reload


def _session_config(cfg: AgentConfig):
    """The Zenoh settings from the config and the files it names, read now: (SessionConfig, deny list or None).
    ValueError (PkiError, RevocationError, a key file) in one line naming the file."""
    from agent.security import deny_list
    from transport.backend import SessionConfig

    t = cfg.transport
    revoked = deny_list(cfg.security, cfg.swarm)
    tls, acl = transport_security(cfg, revoked.names if revoked else ())
    return SessionConfig(backend=t.backend, listen=t.listen, connect=t.connect,
                         multicast_scouting=t.multicast_scouting, lease_ms=t.lease_ms, hub=cfg.swarm, tls=tls,
                         acl_json=acl), revoked


def open_transport(cfg: AgentConfig) -> DaemonTransport:
    from transport.backend import Resumable

    t = cfg.transport
    sc, revoked = _session_config(cfg)
    own = f"/{cfg.id}"
    session = Resumable(sc, remote=lambda key: not key.endswith(own))  # its own beacons come back to it locally
    # where it listens is what its peers are told: a loopback address here is unreachable from other hosts
    log.info("agent %d: transport %s, listening on %s, connecting to %s, multicast scouting %s", cfg.id, t.backend,
             ", ".join(t.listen) or "-", ", ".join(t.connect) or "-", "on" if t.multicast_scouting else "off")
    if t.backend == "zenoh":
        if sc.tls is None:
            log.warning("agent %d: Zenoh is plain TCP: any process that reaches an endpoint can put beacons and "
                        "embeddings (docs/security.md#transport: [security] ca_cert, cert, key)", cfg.id)
        else:
            log.info("agent %d: Zenoh over mutual TLS with %s; ACL on every link; operators %s", cfg.id,
                     cfg.security.ca_cert, ", ".join(cfg.security.tls_operators) or "none (no mission or command "
                                                                                     "can reach this vehicle)")
    ids = set(revoked.vehicle_ids) if revoked else set()
    gate_ids = ids if cfg.security.revoked else None  # a deny list configured: the gate, even while it is empty
    return DaemonTransport(impaired(cfg, session, time.monotonic, gate_ids), session, ids)


def reload_transport(cfg: AgentConfig, tr: DaemonTransport) -> str:
    """SIGHUP: read the [security] files again (certificates, the deny list) and restart the Zenoh session with
    them (docs/security.md#reload). ValueError, with the old session kept, if they are not usable now."""
    sc, revoked = _session_config(cfg)
    t0 = time.monotonic()
    tr.session.restart(sc)
    new = set(revoked.vehicle_ids if revoked else ())
    tr.revoked.update(new)  # in place, added before any is removed: the gate never lets a still-revoked one through
    tr.revoked.intersection_update(new)
    return (f"Zenoh session restarted in {1e3 * (time.monotonic() - t0):.0f} ms with the [security] files read again"
            f"; revoked: {', '.join(revoked.names) if revoked and revoked.names else 'none'}; "
            f"{tr.session.dropped_while_down} messages not sent while it was down (all restarts)")


def _keep_deny_list(cfg: AgentConfig, agent: Agent, t_s: float) -> bool:
    """A pushed deny list, written over the ``[security] revoked`` file before the reload reads it: the file is
    what the reload and the next start take, so a restart keeps the newest list."""
    from transport import revocation

    dl = agent.deny_lists.take()
    try:
        revocation.write(cfg.security.revoked, dl)
    except OSError as e:  # the reload then reads the old file: the old list stands, and says so
        agent._event(t_s, "deny_list", f"cannot write {cfg.security.revoked}: {e.strerror or e}; the list held "
                                       "stays in force")
        return False
    agent.deny_lists.written(dl)
    return True


def transport_security(cfg: AgentConfig, revoked=()) -> tuple[object | None, str]:
    """The TLS files and the ACL this daemon's Zenoh runs with, checked to be this vehicle's on this swarm
    (transport.pki.PkiError, one line naming the file and why: the daemon does not start half-secured).
    (None, ""): plain TCP."""
    from transport.pki import session_security

    if cfg.transport.backend != "zenoh":
        return None, ""
    return session_security(cfg.security.tls_files, cfg.swarm, "vehicle", str(cfg.id), cfg.security.tls_operators,
                            frozenset(revoked))


def impaired(cfg: AgentConfig, backend, clock, revoked: set[int] | frozenset[int] | None = None):
    """``backend`` behind the config's receive-side impairment (if any), timed by ``clock`` (the daemon's
    monotonic clock; simulated time in the lockstep harness). ``revoked`` vehicles' links are cut here, on
    every stream and their liveliness (docs/security.md#revocation: defence in depth behind the ACL); the set
    is read at every message, so a reload that changes it takes effect at once."""
    t = cfg.transport
    if not t.impair.active and revoked is None:
        return backend
    from transport.impair import Impaired

    gate = (lambda sender, _receiver: sender not in revoked) if revoked is not None else None
    return Impaired(backend, cfg.id, t.impair.rules() if t.impair.active else {}, clock, seed=t.impair.seed,
                    gate=gate)


def flight_session(cfg: AgentConfig, nmpc=None) -> FlightSession:
    """The daemon's vehicle: controller (NMPC, safety budget, geofence from the mission area) and PX4 link, flying
    the config tree's own objects (``cfg.controller``, ``cfg.link_config``). ``nmpc``: a built solver to share (the
    lockstep harness clones one for every drone); it must have been built from ``cfg.control.nmpc``."""
    if nmpc is not None and nmpc.cfg != cfg.control.nmpc:
        raise ValueError("flight_session: the shared solver was built for another NMPC config")
    return FlightSession(Px4Link(cfg.link_config), FlightController(cfg.controller, nmpc=nmpc))


def _open_view(cfg: AgentConfig):
    """``--foxglove``: this drone's own live view, or None (off, or its server could not start: logged; it flies on)."""
    if not cfg.view.foxglove:
        return None
    from agent.view import SwarmView, is_loopback, parse_bind

    host, port = parse_bind(cfg.view.foxglove)
    try:
        view = SwarmView(0, None, (host, port), name=f"swarmd agent {cfg.id} ({cfg.swarm})")
    except Exception as e:  # noqa: BLE001 - a port in use: the drone flies without its view
        log.error("agent %d: no live view on %s:%d (%s); flying without it", cfg.id, host, port, e)
        return None
    log.info("agent %d: live view: Foxglove, open connection ws://%s:%d (read-only)", cfg.id, host, view.port)
    if not is_loopback(host):
        log.warning("agent %d: the live view is served on %s, not loopback: anyone who reaches it sees the swarm",
                    cfg.id, host)
    return view


def _view_step(view, agent: Agent, now_s: float, t_sw: float):
    """One step of the drone's own view; a view that raises is closed and dropped (logged), never the flight."""
    try:
        if view.due(now_s):  # the state is built only when something is to be sent (20 Hz at most)
            view.update(now_s, agent.view_state(t_sw))
        return view
    except Exception as e:  # noqa: BLE001
        log.error("agent %d: live view stopped (%s: %s); flying on", agent.cfg.id, type(e).__name__, e)
        view.close()
        return None


async def run_agent(cfg: AgentConfig, *, summary_path: str | None = None, take_control: bool = False,
                    shutdown_trigger=None) -> int:
    """The daemon. ``shutdown_trigger``: an awaitable factory that replaces SIGINT/SIGTERM (tests, embedding)."""
    try:
        transport = open_transport(cfg)
    except ValueError as e:  # PkiError, RevocationError, an operator key file: one line naming the file
        print(f"swarmd agent: security: {e}", file=sys.stderr)
        return 2
    backend = transport.backend
    try:
        planner = make_planner(cfg, backend)
        if cfg.planner.off_loop:  # the live loop flies while the planner thinks (the lockstep harness calls it inline)
            planner = OffLoopPlanner(planner)
        authority = Authority(cfg.security, cfg.swarm, cfg.id)
    except ValueError as e:
        backend.close()
        print(f"swarmd agent: config error: {e}", file=sys.stderr)
        return 2
    notify = Notifier()
    # the first start on a clean machine compiles the NMPC (a minute here, longer on a flight computer):
    # without this, systemd's TimeoutStartSec would kill the build, and every restart would start it again
    notify.send("EXTEND_TIMEOUT_USEC=900000000", "STATUS=building the NMPC (compiled once, then cached)")
    session = flight_session(cfg)
    # back to the unit's own start budget, counted from now (systemd never shortens the original one)
    notify.send("EXTEND_TIMEOUT_USEC=120000000", f"STATUS=NMPC ready ({session.ctrl.nmpc.how}); connecting")
    offset = cfg.clock_offset_s
    clock = (lambda: time.time() + offset) if offset else time.time
    agent = Agent(cfg, backend, session, planner, swarm_clock=clock, authority=authority)
    if not authority.secured:
        log.warning("agent %d: missions and commands are not authenticated (no [security] operator_keys): any "
                    "process that reaches swarm %r's Zenoh can task, land or estop this vehicle", cfg.id, cfg.swarm)

    class _Nbrs:  # the NMPC's neighbours: beacons, validated by the controller
        def latest(self):
            return agent.neighbours.latest()

    runner = VehicleRunner(cfg.link.connect, session, neighbours=_Nbrs(), rate_hz=cfg.control.rate_hz,
                           swarm_clock=clock, profile=cfg.control.profile_ticks)
    view = _open_view(cfg)
    life = FlightLifecycle(session, exit_when_landed=False)
    state = {"ready_sent": False, "next_wd": 0.0, "took_control": False, "reload": False, "reloading": None,
             "resume_watch": False}
    try:  # SIGHUP (systemctl reload): the [security] files read again, the Zenoh session restarted in flight
        asyncio.get_running_loop().add_signal_handler(signal.SIGHUP, state.__setitem__, "reload", True)
    except (RuntimeError, ValueError, NotImplementedError):  # not the main thread (tests, embedding)
        pass
    t_start = time.monotonic()
    ph_cpu = {"airborne": None, "landed": None}  # CPU from take-off to touchdown: the loop's own cost

    def on_stop(reason: str) -> None:
        notify.send("STOPPING=1", "STATUS=landing (stop requested); exiting once disarmed")
        agent.held_by_command = True
        agent._event(time.monotonic() - t_start, "signal", f"stop requested ({reason}): landing under control")

    def on_tick(now: float) -> None:
        nonlocal view
        runner.send(agent.tick(now))
        if agent.deny_lists is not None and agent.deny_lists.pending is not None and state["reloading"] is None:
            if _keep_deny_list(cfg, agent, now - t_start):
                state["reload"] = True  # the session restarts with the new list's ACL and gate, as on SIGHUP
        if state["reload"] and state["reloading"] is None:
            state["reload"] = False
            # on a worker thread: closing and opening a session can take longer than PX4's offboard timeout on a
            # busy host, and the control loop goes on meanwhile (transport.backend.Resumable.restart)
            state["reloading"] = asyncio.get_running_loop().run_in_executor(None, reload_transport, cfg, transport)
        if state["reloading"] is not None and state["reloading"].done():
            fut, state["reloading"] = state["reloading"], None
            try:
                agent._event(now - t_start, "reload", fut.result())
                state["resume_watch"] = True
            except (ValueError, OSError) as e:  # a bad new deny list or certificate: the old session flies on
                agent._event(now - t_start, "reload", f"refused, the session kept as it was: {e}")
        if state["resume_watch"] and transport.session.resumed_after_s is not None:
            state["resume_watch"] = False
            agent._event(now - t_start, "reload", f"data again {transport.session.resumed_after_s:.2f} s after the "
                                                  "session restart")
        if view is not None:  # after the tick's setpoint went out; at the view's own rates
            view = _view_step(view, agent, now, clock())
        for e in session.take_events():
            agent._event(now - t_start, e.kind, e.text, logged=e.kind != "ladder")  # the flight stack logged it
        for t, text in life.events:
            agent._event(t - t_start, "lifecycle", text, logged=True)
        life.events.clear()
        if ph_cpu["airborne"] is None and session.flying:
            ph_cpu["airborne"] = (now, time.process_time())
        elif ph_cpu["airborne"] is not None and ph_cpu["landed"] is None and session.phase is Phase.LANDED:
            ph_cpu["landed"] = (now, time.process_time())
        ph = session.phase
        if take_control and not state["took_control"] and ph is Phase.OBSERVE_ONLY:
            state["took_control"] = session.take_control(now)
        if not state["ready_sent"] and session.state_fresh(now) and ph not in (Phase.BOOT, Phase.PREFLIGHT) \
                and len(agent.neighbours.latest()) >= cfg.safety.min_neighbours:
            state["ready_sent"] = notify.send("READY=1", f"STATUS={ph.value}") or not notify.enabled
        if state["ready_sent"] and agent.healthy and now >= state["next_wd"]:
            state["next_wd"] = now + (notify.watchdog_s or 2.0) / 4.0
            notify.send("WATCHDOG=1", f"STATUS={ph.value}" + (" ARMED, stop requested" if life.stopping and
                                                               session.state.armed else ""))

    runner.idle = agent.idle
    try:
        await run_lifecycle(runner, life, on_tick=on_tick, on_stop=on_stop, shutdown_trigger=shutdown_trigger)
    finally:
        rep = agent.report
        out = {"id": cfg.id, "events": rep.events, "refusal": rep.refusal,
               "mission": rep.mission_id, "outcome": rep.outcome, "stages": rep.stages,
               "missing_vehicles": agent.missing_vehicles(), "join_timeout_landed": bool(agent.join_failed),
               "operator_records_refused": agent.authority.rejected.counts, "secured": agent.authority.secured,
               **flight_report(runner, life), "planner": {"kind": planner.kind, **planner.stats.as_dict(),
                                                          **(planner.as_dict() if hasattr(planner, "as_dict") else {})},
               "clock_bound_ms": round(1e3 * agent._clock_bound, 3),
               "clock_offsets_ms": {str(j): round(1e3 * o.offset_s, 3)
                                    for j, o in agent.offsets.offsets(clock()).items()},
               "neighbours_rejected": agent.neighbours.rejected.counts,
               "cpu": {"process_s": round(time.process_time(), 3), "wall_s": round(time.monotonic() - t_start, 3)}}
        if ph_cpu["airborne"]:
            (a_t, a_c), (b_t, b_c) = ph_cpu["airborne"], ph_cpu["landed"] or (time.monotonic(), time.process_time())
            out["cpu"]["flying_core_pct"] = round(100.0 * (b_c - a_c) / max(b_t - a_t, 1e-9), 2)
        if view is not None:
            view.close()
        agent.close()
        backend.close()
        notify.close()
        if summary_path:
            tmp = Path(summary_path).with_suffix(".tmp")
            tmp.write_text(json.dumps(out, indent=1))
            tmp.replace(summary_path)
    if session.phase is Phase.PREFLIGHT_FAILED:
        print("swarmd agent: refusing to fly: " + "; ".join(session.preflight_problems), file=sys.stderr)
        return 3
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    from agent.config import load_agent_config
    from agent.configtree import ConfigError
    from flight.runner import parse_point

    p = argparse.ArgumentParser(prog="swarmd agent", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="the drone's TOML file (every key optional; defaults from docs/design.md §4)")
    p.add_argument("--id", type=int, help="vehicle id (agent.id)")
    p.add_argument("--swarm", help="swarm name: the Zenoh namespace")
    p.add_argument("--connect", help="PX4 link URL (link.connect): udpin://host:port, udpout://..., serial://dev:baud")
    p.add_argument("--origin", help="the vehicle's local origin in the swarm frame, n,e[,d] metres")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--peer", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--rate-hz", type=float, help="control rate (control.rate_hz)")
    p.add_argument("--nodes", type=int, help="NMPC shooting nodes (control.nodes)")
    p.add_argument("--planner", choices=["gatp", "hungarian"])
    p.add_argument("--bundle", help="GATP model bundle folder")
    p.add_argument("--set-px4-params", metavar="swarm|NAME=VALUE,...",
                   help="PARAM_SET on the vehicle and read back before arming (link.set_px4_params); 'swarm' = "
                        "COM_OBL_RC_ACT=5,COM_OF_LOSS_T=0.5")
    p.add_argument("--mavlink-key", metavar="FILE",
                   help="sign the PX4 link with the vehicle's MAVLink 2 key in FILE (link.signing_key_file)")
    p.add_argument("--take-control", action="store_true",
                   help="take over a vehicle found flying at start (otherwise observe-only)")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="serve this drone's own live Foxglove view (view.foxglove; read-only, loopback by default)")
    p.add_argument("--summary", help="write a JSON report here at exit")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stdout)
    over = {"id": args.id, "swarm": args.swarm, "link.connect": args.connect, "control.rate_hz": args.rate_hz,
            "control.nodes": args.nodes, "planner.kind": args.planner, "planner.bundle": args.bundle,
            "link.set_px4_params": args.set_px4_params, "view.foxglove": args.foxglove,
            "link.signing_key_file": args.mavlink_key}
    try:
        if args.origin:
            o = parse_point(args.origin, name="--origin")
            over["link.origin_ned_m"] = [o[0], o[1], o[2] if len(o) == 3 else 0.0]
        if args.listen or args.peer:
            over["transport.listen"] = args.listen or []
            over["transport.connect"] = args.peer or []
            over["transport.multicast_scouting"] = False
        cfg = load_agent_config(args.config, **over)
    except (ConfigError, ValueError) as e:
        print(f"swarmd agent: config error: {e}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(run_agent(cfg, summary_path=args.summary, take_control=args.take_control))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
