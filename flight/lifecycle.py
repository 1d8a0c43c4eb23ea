"""The one flight lifecycle that ``swarmd fly`` and ``swarmd agent`` both run (docs/design.md §9).

:class:`FlightLifecycle` is the sans-I/O core: it owns the answer to "may this process end
now?" and what a stop request does. A stop lands the vehicle under the session's control
(or hands PX4 its own Land when PX4 is in charge); the process ends only once HEARTBEAT
shows the vehicle disarmed, or when there never was a vehicle to fly. A vehicle that will
not disarm keeps the process up, still streaming, beaconing and commanding LAND, and it
says so every ``warn_every_s``. There is no give-up timeout: an operator who must end a
daemon with an armed vehicle sends SIGKILL, and systemd does that only after
``TimeoutStopSec``.

:func:`run_lifecycle` is the thin asyncio adapter: it installs the shutdown trigger
(SIGINT/SIGTERM by default; any awaitable instead, as hypercorn's ``serve`` takes one), runs
the :class:`~flight.runner.VehicleRunner` and calls the caller's per-tick hook.
:func:`flight_report` is the part of the JSON summary both commands write.
"""

from __future__ import annotations

import asyncio
import logging
import math
import signal
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from flight.link import SIGNING_REFUSALS
from flight.runner import VehicleRunner
from flight.vehicle import FlightSession, Phase

log = logging.getLogger("swarmd.lifecycle")


@dataclass
class LifecycleState:
    """Where the process stands between start and exit (the lifecycle's own record)."""

    stop_requested_s: float | None = None
    stop_reason: str = ""
    exit_reason: str = ""
    armed_warned_s: float = -math.inf
    link_ever_up: bool = False


class FlightLifecycle:
    def __init__(self, session: FlightSession, *, exit_when_landed: bool, warn_every_s: float = 10.0) -> None:
        self.session = session
        self.exit_when_landed = exit_when_landed  # fly: one flight; agent: keeps serving until stopped
        self.warn_every_s = warn_every_s
        self.state = LifecycleState()
        self.events: list[tuple[float, str]] = []

    @property
    def stopping(self) -> bool:
        return self.state.stop_requested_s is not None

    def _event(self, now_s: float, text: str, *, warn: bool = False) -> None:
        self.events.append((now_s, text))
        (log.warning if warn else log.info)("vehicle %d: %s", self.session.link.cfg.sysid, text)

    def request_stop(self, now_s: float, reason: str) -> list[bytes]:
        """A stop (signal, trigger, operator): land; idempotent, a repeat re-issues the landing."""
        first = self.state.stop_requested_s is None
        if first:
            self.state.stop_requested_s = now_s
            self.state.stop_reason = reason
            self._event(now_s, f"stop requested ({reason}): landing under control, exiting once disarmed")
        return self.session.land(now_s)  # idempotent: a landing in progress goes on

    def step(self, now_s: float) -> tuple[list[bytes], bool]:
        """After each control tick: (packets to send, whether the process may end now)."""
        s = self.session
        st = s.state
        self.state.link_ever_up |= s.link.link_up
        disarmed_known = s.link.link_up and not st.armed
        done = ""
        if s.phase is Phase.ESTOP and disarmed_known:
            done = "emergency stop: motors off"
        elif self.stopping:
            if not self.state.link_ever_up:
                done = "stopped before the vehicle's link came up"
            elif disarmed_known:
                done = f"stopped with the vehicle disarmed ({s.phase.value})"
        elif self.exit_when_landed and disarmed_known and s.phase in (Phase.LANDED, Phase.PREFLIGHT_FAILED,
                                                                        Phase.EXTERNAL):
            done = f"flight over ({s.phase.value})"
        if done:
            self.state.exit_reason = done
            return [], True
        out: list[bytes] = []
        if self.stopping and (st.armed or not s.link.link_up) and \
                now_s - max(self.state.armed_warned_s, self.state.stop_requested_s) >= self.warn_every_s:
            self.state.armed_warned_s = now_s
            why = "no heartbeat: its state is unknown" if not s.link.link_up else f"phase {s.phase.value}"
            self._event(now_s, f"vehicle not known to be disarmed ({why}) {now_s - self.state.stop_requested_s:.0f} s "
                               "after the stop request: staying up, streaming and commanding LAND", warn=True)
            out += s.land(now_s)
        return out, False


async def run_lifecycle(runner: VehicleRunner, lifecycle: FlightLifecycle, *,
                        on_tick: Callable[[float], None] | None = None,
                        on_stop: Callable[[str], None] | None = None,
                        shutdown_trigger: Callable[[], Awaitable[object]] | None = None,
                        stop_signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
    """Fly until the lifecycle says the process may end. ``on_stop(reason)`` runs when a stop is requested
    (before the landing starts); ``shutdown_trigger``: an awaitable factory replacing the stop signals."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()

    def request(reason: str) -> None:
        if on_stop is not None and not lifecycle.stopping:
            on_stop(reason)
        runner.send(lifecycle.request_stop(time.monotonic(), reason))

    signals: list[signal.Signals] = []
    trigger_task = None
    if shutdown_trigger is None:
        for sig in stop_signals:
            loop.add_signal_handler(sig, request, f"signal {sig.name}")
            signals.append(sig)
    else:
        async def wait_trigger() -> None:
            await shutdown_trigger()
            request("shutdown trigger")

        trigger_task = asyncio.create_task(wait_trigger())

    def tick(now: float) -> None:
        if on_tick is not None:
            on_tick(now)
        out, done = lifecycle.step(now)
        runner.send(out)
        if done:
            stop.set()

    runner.on_tick = tick
    try:
        await runner.run(stop)
    finally:
        for sig in signals:
            loop.remove_signal_handler(sig)
        if trigger_task is not None:
            trigger_task.cancel()


def flight_report(runner: VehicleRunner, lifecycle: FlightLifecycle) -> dict:
    """What both commands' summaries say about the flight itself."""
    s = lifecycle.session
    st = s.state
    ctrl = s.ctrl
    return {"phase": s.phase.value, "armed_at_exit": bool(st.armed), "link_up_at_exit": s.link.link_up,
            "exit_reason": lifecycle.state.exit_reason, "stop_reason": lifecycle.state.stop_reason,
            "preflight_problems": s.preflight_problems, "ticks": runner.stats.as_dict(),
            "faults": {"ticks": s.fault_ticks, "last": s.last_fault},
            "link_rejected": {k: v for k, v in s.link.counters.items() if k.startswith("non_finite")},
            "link_signed": bool(s.link.cfg.signing_key_hex),
            "link_signing_refused": {k: s.link.counters[k] for k in SIGNING_REFUSALS},
            "controller": dict(ctrl.stats, failed_by_status=dict(ctrl.failed_by_status)),
            "solver": ctrl.nmpc.how,
            **({"tick_profile": runner.profile.as_dict()} if runner.profile.enabled else {})}
