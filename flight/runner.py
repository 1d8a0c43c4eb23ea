"""The asyncio adapter around one :class:`~flight.vehicle.FlightSession`.

Received bytes are fed to the session from the transport callback; a control task wakes
on a fixed 100 Hz grid of slots (local monotonic clock) and sends what the session's tick
returns. A tick is *on time* only when its setpoint comes from a solve completed inside
its own slot (docs/design.md §6); ticks served by the failure ladder are counted separately,
and slots the loop slept through count as missed.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np

from flight.counting import worth_logging
from flight.io import LinkUrl, MavTransport
from flight.neighbours import NeighbourSource, NeighbourState
from flight.profile import NO_PROFILE, TickProfile
from flight.vehicle import FlightSession

log = logging.getLogger("swarmd.runner")


QUANTILES_PCT = (1, 5, 10, 25, 50, 75, 90, 95, 99, 99.9)


@dataclass
class TickStats:
    """docs/design.md §6: a flying tick is *missed* unless it sent a fresh, successful NMPC setpoint on time, so
    ``missed`` = late + fallback (+ faults); the parts are reported beside it."""

    slots: int = 0
    on_time: int = 0
    late: int = 0  # late or skipped slots, and solves that did not finish within their slot
    fallback: int = 0  # setpoints from the failure ladder (shifted solution, braking, internal faults)
    faults: int = 0  # ticks whose code raised (counted, logged, served by the ladder)
    hook_errors: int = 0  # the daemon's per-tick hook raised (counted, logged; flight goes on)
    idle: int = 0  # ticks outside flight (no solve expected)
    solve_s: list = field(default_factory=list)
    tick_s: list = field(default_factory=list)
    solved_tick_s: list = field(default_factory=list)  # start to send of ticks flown by a fresh solve

    @property
    def missed(self) -> int:
        return self.late + self.fallback

    def as_dict(self) -> dict:
        def q(v, p):
            return round(float(np.percentile(v, p)) * 1e3, 3) if v else None

        flying = self.on_time + self.missed
        return {"slots": self.slots, "on_time": self.on_time, "missed": self.missed, "late": self.late,
                "fallback": self.fallback, "faults": self.faults, "hook_errors": self.hook_errors,
                "idle": self.idle, "missed_pct": round(100.0 * self.missed / flying, 3) if flying else 0.0,
                "solve_ms_median": q(self.solve_s, 50), "solve_ms_p99": q(self.solve_s, 99),
                "tick_ms_median": q(self.tick_s, 50), "tick_ms_p99": q(self.tick_s, 99),
                # the distribution the lockstep harness draws its compute time from (stress/compute.py)
                "solved_tick_ms_quantiles": {str(p): q(self.solved_tick_s, p) for p in QUANTILES_PCT}
                if self.solved_tick_s else {}}


class NoNeighbours:
    def latest(self) -> dict[int, NeighbourState]:
        return {}


async def _sleep_until(t_s: float) -> None:
    await asyncio.sleep(max(0.0, t_s - time.monotonic()))


class VehicleRunner:
    def __init__(self, url: str | LinkUrl, session: FlightSession, *, neighbours: NeighbourSource | None = None,
                 rate_hz: float = 100.0, swarm_clock: Callable[[], float] = time.time,
                 profile: bool = False) -> None:
        self.url = url if isinstance(url, LinkUrl) else LinkUrl.parse(url)
        self.session = session
        self.neighbours = neighbours or NoNeighbours()
        self.period_s = 1.0 / rate_hz
        self.swarm_clock = swarm_clock
        self.transport = MavTransport(self.url)
        self.stats = TickStats()
        self.on_tick: Callable[[float], None] | None = None  # after each tick (commands, display)
        # between ticks: await idle(t) returns by monotonic time t (a daemon serves its planner meanwhile)
        self.idle: Callable[[float], Awaitable[None]] = _sleep_until
        # where each tick's CPU goes (flight/profile.py): off unless asked for (swarmd bench tick)
        self.profile = TickProfile() if profile else NO_PROFILE
        session.prof = session.ctrl.prof = self.profile

    def _on_bytes(self, data: bytes, now_s: float) -> None:
        if self.profile.enabled:
            t0 = time.thread_time()
            self.session.receive(data, now_s, stream=self.transport.stream)
            self.profile.add("mavlink_in", time.thread_time() - t0)
            return
        self.session.receive(data, now_s, stream=self.transport.stream)

    def send(self, packets: list[bytes]) -> None:
        for p in packets:
            self.transport.send(p)

    async def run(self, stop: asyncio.Event) -> None:
        await self.transport.open(self._on_bytes)
        try:
            next_slot = time.monotonic()
            while not stop.is_set():
                now = time.monotonic()
                if now < next_slot:
                    await self.idle(next_slot)
                    self.profile.mark("between_ticks")
                    continue
                late_slots = int((now - next_slot) / self.period_s)
                if late_slots:
                    self.stats.late += late_slots
                    self.stats.slots += late_slots
                    next_slot += late_slots * self.period_s
                slot_end = next_slot + self.period_s
                self.transport.poll()  # the newest state, whatever the loop's callbacks have not read yet
                self._tick(time.monotonic(), slot_end, 1 + late_slots)
                next_slot = slot_end
                if self.on_tick is not None:
                    try:
                        self.on_tick(time.monotonic())
                    except Exception as e:  # the daemon's hook (planner, commands, status): log, keep flying
                        self.stats.hook_errors += 1
                        if worth_logging(self.stats.hook_errors):
                            log.exception("vehicle %d: tick hook raised (%d so far): %r",
                                          self.session.link.cfg.sysid, self.stats.hook_errors, e)
                self.profile.mark("daemon_hook")
                await asyncio.sleep(0)  # let received datagrams in before the next slot
                self.profile.mark("between_ticks")
        finally:
            self.transport.close()

    def _tick(self, now: float, slot_end: float, slots_spanned: int = 1) -> None:
        ses = self.session
        before = ses.on_time_ticks + ses.fallback_ticks
        prof = self.profile
        if prof.enabled:
            prof.start(slots_spanned)
        try:
            out = ses.tick(now, self.swarm_clock(), self.neighbours.latest(), budget_s=slot_end - time.monotonic())
            prof.mark("setpoint")
        except Exception as e:  # docs/design.md §9: nothing escapes a control tick (the session's own guard failed)
            self.stats.faults += 1
            self.stats.fallback += 1
            self.stats.slots += 1
            if worth_logging(self.stats.faults):
                log.exception("vehicle %d: control tick raised (%d so far): %r", ses.link.cfg.sysid,
                              self.stats.faults, e)
            return
        self.send(out)
        prof.mark("send")
        done = time.monotonic()
        st = self.stats
        st.slots += 1
        st.tick_s.append(done - now)
        if ses.on_time_ticks + ses.fallback_ticks == before:
            st.idle += 1
            return
        if prof.enabled:
            prof.flying()
        sp = ses.last_setpoint
        st.solve_s.append(sp.solve_s)
        if sp.solved:
            st.solved_tick_s.append(done - now)
        if not sp.solved:
            st.fallback += 1
        elif done <= slot_end:
            st.on_time += 1
        else:
            st.late += 1
        if len(st.tick_s) > 200_000:  # bounded memory on long flights
            del st.tick_s[:100_000]
            del st.solve_s[:100_000]
        if len(st.solved_tick_s) > 200_000:
            del st.solved_tick_s[:100_000]


def parse_point(text: str, *, n: int = 3, name: str = "point") -> tuple[float, ...]:
    parts = [p for p in text.split(",") if p.strip()]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError as e:
        raise ValueError(f"{name} {text!r}: expected comma-separated numbers") from e
    if len(vals) not in (n - 1, n) or not all(map(math.isfinite, vals)):
        raise ValueError(f"{name} {text!r}: expected {n - 1} or {n} finite numbers")
    return vals
