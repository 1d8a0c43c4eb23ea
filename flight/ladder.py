"""The failure ladder, sans-I/O (docs/design.md §9, docs/flight.md#ladder).

Solver failure or overrun -> the shifted previous solution for at most ``shifted_max``
ticks -> a braking fallback that still respects the neighbours -> land after
``brake_s``. A state estimate older than ``stale_s`` -> hold (PX4's own Hold, since we
can no longer close the loop), then land after ``lost_s``. Every transition is an
event, and :meth:`neighbour_mode` is the flag the beacons carry.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from flight.neighbours import NeighbourMode


class Rung(enum.Enum):
    NOMINAL = "nominal"
    SHIFTED = "shifted"  # previous solution, shifted in time
    BRAKING = "braking"  # analytic braking with neighbour avoidance
    HOLD = "hold"  # state estimate stale: PX4 Hold commanded
    LANDING = "landing"  # end of the ladder: land


@dataclass(frozen=True)
class LadderConfig:
    shifted_max: int = 10  # ticks served by the previous solution before braking
    recover_ticks: int = 10  # consecutive good solves that bring a braking vehicle back to nominal
    brake_s: float = 3.0  # braking this long without recovery -> land
    stale_s: float = 0.25  # state estimate older than this -> hold
    lost_s: float = 2.0  # stale this long -> land

    def __post_init__(self) -> None:
        if self.shifted_max < 0 or self.recover_ticks < 1:
            raise ValueError("ladder.shifted_max must be >= 0 and ladder.recover_ticks >= 1")
        if not (self.brake_s > 0 and 0 < self.stale_s < self.lost_s):
            raise ValueError("ladder: need brake_s > 0 and 0 < stale_s < lost_s")


@dataclass(frozen=True)
class LadderEvent:
    t_s: float
    old: Rung
    new: Rung
    reason: str


class FailureLadder:
    def __init__(self, cfg: LadderConfig = LadderConfig()) -> None:
        self.cfg = cfg
        self.rung = Rung.NOMINAL
        self.failures = 0
        self.good = 0
        self._since_s = -math.inf
        self._stale_since_s: float | None = None
        self.events: list[LadderEvent] = []

    def _go(self, now_s: float, new: Rung, reason: str) -> None:
        if new is not self.rung:
            self.events.append(LadderEvent(now_s, self.rung, new, reason))
            self.rung = new
            self._since_s = now_s

    def update(self, now_s: float, *, state_age_s: float, solve_ok: bool | None) -> Rung:
        """One control tick. ``solve_ok`` None: no solve was attempted (state stale, or shed while braking)."""
        cfg = self.cfg
        if self.rung is Rung.LANDING:
            return self.rung
        if state_age_s > cfg.stale_s:
            if self._stale_since_s is None:
                self._stale_since_s = now_s - (state_age_s - cfg.stale_s)
            if now_s - self._stale_since_s >= cfg.lost_s:
                self._go(now_s, Rung.LANDING, f"state estimate lost for {now_s - self._stale_since_s:.2f} s")
            else:
                self._go(now_s, Rung.HOLD, f"state estimate {state_age_s * 1e3:.0f} ms old")
            return self.rung
        if self.rung is Rung.HOLD:
            # never retake control in the air on our own: PX4 holds until someone commands otherwise
            return self.rung
        self._stale_since_s = None
        if solve_ok:
            self.failures = 0
            self.good += 1
            if self.rung is Rung.SHIFTED:
                self._go(now_s, Rung.NOMINAL, "solver recovered")
            elif self.rung is Rung.BRAKING and self.good >= cfg.recover_ticks:
                self._go(now_s, Rung.NOMINAL, f"{self.good} good solves")
        elif solve_ok is False:  # None: no solve was attempted this tick (load shedding while braking)
            self.good = 0
            self.failures += 1
            if self.rung is Rung.NOMINAL or self.rung is Rung.SHIFTED:
                if self.failures <= cfg.shifted_max:
                    self._go(now_s, Rung.SHIFTED, "solver failure or overrun")
                else:
                    self._go(now_s, Rung.BRAKING, f"{self.failures} consecutive solver failures")
        if self.rung is Rung.BRAKING and now_s - self._since_s >= cfg.brake_s:
            self._go(now_s, Rung.LANDING, f"braking for {cfg.brake_s:.1f} s without recovery")
        return self.rung

    def land(self, now_s: float, reason: str) -> None:
        self._go(now_s, Rung.LANDING, reason)

    def take_events(self) -> list[LadderEvent]:
        out, self.events = self.events, []
        return out

    def neighbour_mode(self) -> NeighbourMode:
        if self.rung is Rung.NOMINAL:
            return NeighbourMode.MISSION
        if self.rung is Rung.LANDING:
            return NeighbourMode.LANDING
        return NeighbourMode.FALLBACK
