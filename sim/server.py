"""asyncio adapter around :class:`sim.world.SimWorld`: UDP sockets, real-time pacing,
the ground-truth feed and the run's log folder. No simulation logic lives here."""

from __future__ import annotations

import asyncio
import csv
import json
import logging
import select
import socket
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from flight.neighbours import encode_truth_feed
from sim.config import SimConfig
from sim.world import SimWorld

log = logging.getLogger("swarmd.sim")

MAX_CATCHUP_S = 0.1  # behind by more than this, the simulation slips instead of bursting


class VehicleSockets:
    """The vehicles' UDP sockets, drained once per wake-up instead of one loop callback per
    datagram: a setpoint only takes effect at the next physics advance anyway, and 1000
    setpoints/s as event-loop callbacks cost more CPU than the whole physics."""

    def __init__(self, host: str, ports: list[int]) -> None:
        self.socks: list[socket.socket] = []
        self._epoll = select.epoll()
        self._index: dict[int, int] = {}
        try:
            for i, port in enumerate(ports):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.socks.append(sock)
                sock.setblocking(False)
                sock.bind((host, port))
                self._epoll.register(sock.fileno(), select.EPOLLIN)
                self._index[sock.fileno()] = i
        except OSError:
            self.close()
            raise
        self.send_errors = 0
        self.recv_errors = 0

    def drain(self, on_datagram) -> None:
        for fd, _ in self._epoll.poll(0):
            i = self._index[fd]
            sock = self.socks[i]
            while True:
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    break
                except OSError:  # ICMP port unreachable from an earlier send: expected, counted
                    self.recv_errors += 1
                    break
                on_datagram(i, data)

    def sendto(self, i: int, data: bytes, addr) -> None:
        try:
            self.socks[i].sendto(data, addr)
        except OSError:  # no listener yet (ICMP) or a full buffer: telemetry is droppable
            self.send_errors += 1

    def close(self) -> None:
        for sock in self.socks:
            sock.close()
        self.socks.clear()
        self._epoll.close()


class TrajectoryLog:
    """Ground truth at ``rate_hz`` as CSV, events as JSON lines, a summary at the end."""

    COLUMNS = ["t_s", "id", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps",
               "qw", "qx", "qy", "qz", "armed", "mode", "on_ground", "m0", "m1", "m2", "m3"]

    def __init__(self, folder: Path, world: SimWorld) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.world = world
        self._traj_file = (folder / "trajectory.csv").open("w", newline="")
        self._traj = csv.writer(self._traj_file)
        self._traj.writerow(self.COLUMNS)
        self._events = (folder / "events.jsonl").open("w")
        self._n_events = 0
        self._last_flush = time.monotonic()

    def sample(self) -> None:
        w = self.world
        s = w.truth
        t = round(w.now_s, 4)
        rows = np.concatenate([s.pos_ned_m, s.vel_ned_mps, s.q_nb], axis=1).round(4)
        for i, c in enumerate(w.commanders):
            self._traj.writerow([t, i, *rows[i].tolist(), int(c.armed), c.nav_state.value, int(s.on_ground[i]),
                                 *s.motor_norm[i].round(3).tolist()])
        for t_ev, i, text in w.events[self._n_events:]:
            self._events.write(json.dumps({"t_s": round(t_ev, 4), "id": i, "event": text}) + "\n")
        self._n_events = len(w.events)
        if time.monotonic() - self._last_flush > 1.0:  # nothing lost beyond a second on a crash
            self._traj_file.flush()
            self._events.flush()
            self._last_flush = time.monotonic()

    def close(self, summary: dict) -> None:
        self.sample()
        self._traj_file.close()
        self._events.close()
        (self.folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


class SimServer:
    def __init__(self, cfg: SimConfig, *, log_dir: str | Path | None = None) -> None:
        self.cfg = cfg
        self.world = SimWorld(cfg)
        self.lock = threading.Lock()  # for readers on other threads (tests)
        self.log = TrajectoryLog(Path(log_dir), self.world) if log_dir else None
        self._socks: VehicleSockets | None = None
        self._remotes = [(cfg.vehicle_hosts[i] if cfg.vehicle_hosts else cfg.host, cfg.send_base_port + i)
                         for i in range(cfg.vehicles)]
        self._feed_sock: socket.socket | None = None
        self._feed_queue: deque[tuple[float, bytes]] = deque()
        self.slip_s = 0.0
        self.wakeups = 0
        self.max_wake_gap_s = 0.0  # longest wall-clock time between two wake-ups: how long the world went silent
        self._wall0 = 0.0

    # --- sockets ---------------------------------------------------------------------
    async def open(self) -> None:
        cfg = self.cfg
        try:
            self._socks = VehicleSockets(cfg.host, [cfg.bind_base_port + i for i in range(cfg.vehicles)])
            if cfg.feed.enabled:
                self._feed_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._feed_sock.setblocking(False)
                self._feed_sock.bind((cfg.host, 0))
        except OSError as e:
            self.close_sockets()
            raise OSError(f"cannot bind the simulator's UDP ports ({e.strerror}): is another simulator or "
                          f"PX4 SITL running? Choose other bind/send bases.") from None

    def close_sockets(self) -> None:
        if self._socks:
            self._socks.close()
            self._socks = None
        if self._feed_sock:
            self._feed_sock.close()
            self._feed_sock = None

    @property
    def send_errors(self) -> int:
        return self._socks.send_errors if self._socks else 0

    def _receive_locked(self, i: int, data: bytes) -> None:
        self.world.receive(i, data, self.world.now_s)

    # --- pacing ----------------------------------------------------------------------
    def sim_time_now(self) -> float:
        return (time.monotonic() - self._wall0) * self.cfg.speed - self.slip_s

    async def run(self, *, duration_s: float | None = None, stop: asyncio.Event | None = None,
                  on_status=None, status_period_s: float = 1.0) -> dict:
        cfg = self.cfg
        world = self.world
        period = 1.0 / cfg.wake_hz
        feed_period = 1.0 / cfg.feed.rate_hz
        log_period = 1.0 / cfg.log_rate_hz
        next_feed = 0.0
        next_log = 0.0
        next_status = 0.0
        self._wall0 = time.monotonic()
        stop = stop or asyncio.Event()
        k = 0
        last_wake = self._wall0
        while not stop.is_set():
            wake = time.monotonic()
            self.max_wake_gap_s = max(self.max_wake_gap_s, wake - last_wake)
            last_wake = wake
            target = self.sim_time_now()
            if duration_s is not None and target >= duration_s:
                target = duration_s
            behind = target - world.now_s
            if behind > MAX_CATCHUP_S:
                self.slip_s += behind - MAX_CATCHUP_S
                target = world.now_s + MAX_CATCHUP_S
            with self.lock:
                self._socks.drain(self._receive_locked)
                world.advance(target)
                out = world.poll(world.now_s)
            for i, data in out:
                self._socks.sendto(i, data, self._remotes[i])
            if self._feed_sock:
                if world.now_s >= next_feed:
                    next_feed = max(next_feed + feed_period, world.now_s)
                    self._sample_feed()
                self._release_feed()
            if self.log and world.now_s >= next_log:
                next_log = max(next_log + log_period, world.now_s)
                self.log.sample()
            if on_status and world.now_s >= next_status:
                next_status += status_period_s
                on_status(self)
            if duration_s is not None and world.now_s >= duration_s - 1e-9:
                break
            k += 1
            self.wakeups += 1
            delay = self._wall0 + k * period / cfg.speed - time.monotonic()
            if delay < -0.05:  # resynchronize after a stall instead of spinning
                k = int((time.monotonic() - self._wall0) * cfg.wake_hz)
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
        return self.summary()

    def _sample_feed(self) -> None:
        s = self.world.truth
        payload = encode_truth_feed(time.time(), np.arange(self.world.n), s.pos_ned_m, s.vel_ned_mps)
        age = self.cfg.feed.added_age_s / self.cfg.speed
        self._feed_queue.append((time.monotonic() + age, payload))

    def _release_feed(self) -> None:
        """Deliver samples whose added age has passed (checked at every wake-up)."""
        now = time.monotonic()
        while self._feed_queue and self._feed_queue[0][0] <= now:
            data = self._feed_queue.popleft()[1]
            for i in range(self.world.n):
                try:
                    self._feed_sock.sendto(data, (self.cfg.host, self.cfg.feed.base_port + i))
                except OSError:  # nobody listening on that feed port (yet)
                    pass

    def summary(self) -> dict:
        with self.lock:
            s = self.world.summary()
        s.update({"speed": self.cfg.speed, "slip_s": round(self.slip_s, 4),
                  "max_wake_gap_s": round(self.max_wake_gap_s, 4), "send_errors": self.send_errors})
        return s

    def finish(self) -> dict:
        summary = self.summary()
        if self.log:
            self.log.close(summary)
        self.close_sockets()
        return summary


class SimThread:
    """Runs a :class:`SimServer` on its own thread and event loop (for tests and tools)."""

    def __init__(self, cfg: SimConfig, *, log_dir: str | Path | None = None) -> None:
        self.server = SimServer(cfg, log_dir=log_dir)
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.result: dict | None = None
        self._thread = threading.Thread(target=self._main, name="swarmd-sim", daemon=True)

    @property
    def world(self) -> SimWorld:
        return self.server.world

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def go():
            self._stop = asyncio.Event()
            try:
                await self.server.open()
            except BaseException as e:
                self._error = e
                self._ready.set()
                return
            self._ready.set()
            try:
                await self.server.run(stop=self._stop)
            finally:
                self.result = self.server.finish()

        self._loop.run_until_complete(go())
        self._loop.close()

    def start(self) -> SimThread:
        self._thread.start()
        self._ready.wait(10)
        if self._error:
            raise self._error
        return self

    def stop(self) -> dict | None:
        if self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        return self.result

    def __enter__(self) -> SimThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def snapshot(self):
        with self.server.lock:
            return self.world.truth.copy(), self.world.now_s
