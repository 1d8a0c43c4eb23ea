"""systemd's watchdog for the launcher's daemons (sans-I/O): what ``deploy/systemd/swarmd@.service`` does on a
drone, done by ``swarmd launch --watchdog S`` on one machine (docs/faults.md scenario 12).

A daemon pings ``WATCHDOG=1`` on its notify socket after ``READY=1`` (agent/notify.py). When no ping has come
for ``watchdog_s`` the unit's watchdog fires: SIGABRT, then SIGCONT (systemd always follows a kill signal with
SIGCONT, so that a stopped process can die), then SIGKILL if it is still there after ``abort_timeout_s``. A
daemon that died is started again after ``restart_s`` (``Restart=on-failure``), at most ``burst`` times in
``burst_window_s`` (``StartLimitBurst``, ``StartLimitIntervalSec``). A daemon that exits 0 is not restarted.
The adapter (swarm/launch.py) owns the sockets and processes; this decides what is due.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class WatchdogConfig:
    watchdog_s: float = 2.0  # WatchdogSec
    abort_timeout_s: float = 5.0  # TimeoutAbortSec: SIGABRT, then SIGKILL
    restart_s: float = 1.0  # RestartSec
    burst: int = 5  # StartLimitBurst
    burst_window_s: float = 60.0  # StartLimitIntervalSec

    def __post_init__(self) -> None:
        if not 0.2 <= self.watchdog_s <= 600.0:
            raise ValueError("the watchdog must be in [0.2, 600] s")


@dataclass
class _Unit:
    ready: bool = False
    last_ping_s: float = -math.inf
    aborted_at_s: float | None = None
    died_at_s: float | None = None
    starts_s: list[float] = field(default_factory=list)
    gave_up: bool = False


class Watchdog:
    def __init__(self, cfg: WatchdogConfig, vids, now_s: float) -> None:
        self.cfg = cfg
        self.units = {v: _Unit(starts_s=[now_s]) for v in vids}
        self.restarts = dict.fromkeys(self.units, 0)
        self.log: list[dict] = []  # what the watchdog did, for the run's summary

    def message(self, vid: int, text: str, now_s: float) -> None:
        """A notify datagram from ``vid``'s daemon (sd_notify: NAME=VALUE lines)."""
        u = self.units.get(vid)
        if u is None:
            return
        fields = dict(line.split("=", 1) for line in text.splitlines() if "=" in line)
        if fields.get("READY") == "1":
            u.ready = True
            u.last_ping_s = now_s
        if fields.get("WATCHDOG") == "1" and u.ready:
            u.last_ping_s = now_s

    def step(self, now_s: float, exit_codes: dict[int, int | None]) -> list[tuple[int, str]]:
        """What is due now, by vehicle: "abort" (SIGABRT then SIGCONT), "kill" (SIGKILL), "restart".
        ``exit_codes``: each daemon's exit code, None while it runs."""
        out = []
        c = self.cfg
        for vid, u in self.units.items():
            code = exit_codes.get(vid)
            if code is None:
                if u.aborted_at_s is None and u.ready and now_s - u.last_ping_s > c.watchdog_s:
                    u.aborted_at_s = now_s
                    out.append((vid, "abort"))
                    self._log(now_s, vid, "watchdog", f"no WATCHDOG=1 for {now_s - u.last_ping_s:.1f} s: SIGABRT")
                elif u.aborted_at_s is not None and now_s - u.aborted_at_s > c.abort_timeout_s:
                    u.aborted_at_s = math.inf  # SIGKILL once
                    out.append((vid, "kill"))
                    self._log(now_s, vid, "kill", f"still there {c.abort_timeout_s:g} s after SIGABRT: SIGKILL")
                continue
            if u.died_at_s is None and not u.gave_up:
                u.died_at_s = now_s
                if code == 0:  # a clean exit: Restart=on-failure leaves it
                    u.gave_up = True
                    continue
                self._log(now_s, vid, "died", f"exit code {code}")
            if u.gave_up or u.died_at_s is None or now_s - u.died_at_s < c.restart_s:
                continue
            recent = [t for t in u.starts_s if now_s - t < c.burst_window_s]
            if len(recent) >= c.burst:
                u.gave_up = True
                self._log(now_s, vid, "gave-up", f"{len(recent)} starts in {c.burst_window_s:g} s (StartLimitBurst)")
                continue
            out.append((vid, "restart"))
            self.units[vid] = _Unit(starts_s=[*recent, now_s])
            self.restarts[vid] += 1
            self._log(now_s, vid, "restart", f"start {len(recent) + 1}")
        return out

    def _log(self, now_s: float, vid: int, what: str, text: str) -> None:
        self.log.append({"t_s": round(now_s, 3), "vehicle": vid, "event": what, "text": text})

    def report(self) -> dict:
        return {"watchdog": self.log, "restarts": {str(v): n for v, n in self.restarts.items() if n}}
