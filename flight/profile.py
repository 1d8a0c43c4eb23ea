"""Where a control tick's CPU goes, stage by stage (``swarmd bench tick``; docs/bench/tick.md).

A :class:`TickProfile` is a chain of marks on the main thread's CPU clock: each ``mark(stage)`` charges the CPU
time since the previous mark to ``stage``. Work that runs inside another stage's span (the MAVLink datagrams the
transport hands over while the loop waits for its next slot) is timed on its own with ``add`` and taken out of
the enclosing stage. One row per flying tick runs from that tick's start to the next tick's start, so a row is
everything the process spent for one tick: the main thread's stages, the rest of the main thread (``loop``:
asyncio and whatever no mark names), and the process's other threads (Zenoh's, the garbage collector's helpers).

The cores take a profile as an injected object: :data:`NO_PROFILE`'s marks do nothing, so a daemon that does not
profile pays one method call per mark.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

# in the order a tick runs them
STAGES = ("mavlink_in", "link", "state", "neighbours", "nmpc", "setpoint", "send", "swarm_in", "beacon_out", "planner",
          "daemon_hook", "between_ticks", "loop", "other_threads")
ROW_LIMIT = 100_000  # rows kept (at 100 Hz, 1000 s of flight)


class NoProfile:
    """The default: nothing is timed."""

    enabled = False

    def mark(self, stage: str) -> None:
        pass

    def add(self, stage: str, cpu_s: float) -> None:
        pass


NO_PROFILE = NoProfile()


class TickProfile:
    enabled = True

    def __init__(self, thread_clock: Callable[[], float] = time.thread_time,
                 process_clock: Callable[[], float] = time.process_time) -> None:
        self._clock, self._pclock = thread_clock, process_clock
        self._index = {s: i for i, s in enumerate(STAGES)}
        self._acc = np.zeros(len(STAGES))
        self._nested = 0.0
        self._t0: float | None = None
        self._p0 = 0.0
        self._last = 0.0
        self._flying = False
        self.rows: list[np.ndarray] = []  # seconds of CPU per stage, one row per flying tick
        self.spans: list[int] = []  # the control slots each row covers (more than one where the loop skipped)

    def start(self, slots_spanned: int = 1) -> None:
        """At a tick's start: the previous tick's row ends here, covering ``slots_spanned`` control slots (one, or
        more where the loop fell behind and skipped slots: their datagrams and background work are in this row)."""
        t, p = self._clock(), self._pclock()
        if self._t0 is not None and self._flying:
            row = self._acc.copy()
            main = t - self._t0
            row[self._index["loop"]] = max(0.0, main - float(np.sum(row)))
            row[self._index["other_threads"]] = max(0.0, (p - self._p0) - main)
            self.rows.append(row)
            self.spans.append(max(1, int(slots_spanned)))
            if len(self.rows) > ROW_LIMIT:
                del self.rows[: ROW_LIMIT // 2]
                del self.spans[: ROW_LIMIT // 2]
        self._acc[:] = 0.0
        self._nested = 0.0
        self._t0, self._p0, self._last = t, p, t
        self._flying = False

    def flying(self) -> None:
        """This tick flew (a solve was due): its row is kept."""
        self._flying = True

    def mark(self, stage: str) -> None:
        if self._t0 is None:
            return
        t = self._clock()
        self._acc[self._index[stage]] += max(0.0, t - self._last - self._nested)
        self._nested = 0.0
        self._last = t

    def add(self, stage: str, cpu_s: float) -> None:
        """Work timed on its own inside the span the next mark closes (taken out of that mark's stage)."""
        if self._t0 is None:
            return
        self._acc[self._index[stage]] += cpu_s
        self._nested += cpu_s

    def as_dict(self) -> dict:
        """Per stage and all in, over the flying ticks: median, p99 and mean, in microseconds of CPU; and all in per
        control slot (a row's total over the slots it covers), which is what a paced loop costs per period."""
        if not self.rows:
            return {"ticks": 0}
        a = np.array(self.rows) * 1e6
        total = a.sum(axis=1)
        spans = np.array(self.spans, dtype=float)

        def q(v: np.ndarray) -> dict:
            return {"median_us": round(float(np.median(v)), 1), "p99_us": round(float(np.percentile(v, 99)), 1),
                    "mean_us": round(float(np.mean(v)), 1)}

        return {"ticks": len(a), "ticks_with_skipped_slots": int(np.sum(spans > 1)),
                "slots": int(np.sum(spans)), "all_in": q(total), "all_in_per_slot": q(total / spans),
                "stages": {s: q(a[:, i]) for i, s in enumerate(STAGES)}}
