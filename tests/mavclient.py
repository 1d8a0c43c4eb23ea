"""A small blocking MAVLink companion for tests: real UDP on 127.0.0.1, pymavlink bytes."""

from __future__ import annotations

import math
import socket
import threading
import time

from flight.mavlink_io import COMPANION_COMPID, PX4_MAIN_OFFBOARD, DatagramParser, Encoder, mavlink

M = mavlink
ATT_MASK = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # 7: attitude + thrust
RATE_MASK = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128: body rates + thrust


class MavClient:
    def __init__(self, cfg, index: int = 0, *, sysid: int | None = None, compid: int = COMPANION_COMPID) -> None:
        self.sysid = index + 1
        self.remote = (cfg.host, cfg.bind_base_port + index)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((cfg.host, cfg.send_base_port + index))
        self.sock.settimeout(0.05)
        self.enc = Encoder(self.sysid if sysid is None else sysid, compid)
        self.parser = DatagramParser()
        self.lock = threading.Lock()
        self._stream: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self._pending: list = []
        self.setpoint = (ATT_MASK, [1.0, 0.0, 0.0, 0.0], (0.0, 0.0, 0.0), 0.0)

    def close(self) -> None:
        self.stop_stream()
        self.sock.close()

    # --- sending ---------------------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def send(self, msg) -> None:
        with self.lock:
            data = self.enc.pack(msg)
        self.send_raw(data)

    def command(self, cmd: int, *params: float, target: int | None = None) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(self.sysid if target is None else target, 1, cmd, 0, *p))

    def attitude_target(self, mask: int, q, rates, thrust: float, target: int | None = None) -> None:
        self.send(M.MAVLink_set_attitude_target_message(
            0, self.sysid if target is None else target, 1, mask, [float(v) for v in q], *map(float, rates),
            float(thrust)))

    def stream_setpoints(self, rate_hz: float = 50.0) -> None:
        """Send ``self.setpoint`` at ``rate_hz`` from a thread until stop_stream()."""
        self.stop_stream()
        self._stream_stop.clear()

        def loop():
            period = 1.0 / rate_hz
            nxt = time.monotonic()
            while not self._stream_stop.is_set():
                mask, q, rates, thrust = self.setpoint
                self.attitude_target(mask, q, rates, thrust)
                nxt += period
                self._stream_stop.wait(max(0.0, nxt - time.monotonic()))

        self._stream = threading.Thread(target=loop, daemon=True)
        self._stream.start()

    def stop_stream(self) -> None:
        if self._stream:
            self._stream_stop.set()
            self._stream.join(2)
            self._stream = None

    # --- receiving -------------------------------------------------------------------
    def recv_all(self, duration_s: float) -> list:
        out = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            out.extend(m for _, m in self._recv_once())
        return out

    def _recv_once(self) -> list:
        if self._pending:
            out, self._pending = self._pending, []
            return out
        try:
            data = self.sock.recv(65536)
        except TimeoutError:
            return []
        t = time.monotonic()
        return [(t, m) for m in self.parser.parse(data).messages]

    def drain(self) -> None:
        """Drop everything already received (old telemetry queued in the socket)."""
        self._pending = []
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def recv_timed(self, duration_s: float) -> list[tuple[float, object]]:
        out = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            out.extend(self._recv_once())
        return out

    def wait_for(self, pred, timeout_s: float = 3.0):
        """First message matching ``pred``; messages after it in the same datagram are kept."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            batch = self._recv_once()
            for k, (_, m) in enumerate(batch):
                if pred(m):
                    self._pending = batch[k + 1:] + self._pending
                    return m
        return None

    def wait_type(self, name: str, timeout_s: float = 3.0, pred=lambda m: True):
        return self.wait_for(lambda m: m.get_type() == name and pred(m), timeout_s)

    def ack(self, cmd: int, timeout_s: float = 2.0):
        m = self.wait_type("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)
        return None if m is None else m.result

    def heartbeat(self, timeout_s: float = 2.5):
        return self.wait_type("HEARTBEAT", timeout_s)

    # --- procedures ------------------------------------------------------------------
    def set_offboard(self) -> int | None:
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)
        return self.ack(M.MAV_CMD_DO_SET_MODE)

    def arm(self, force: bool = False) -> int | None:
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)
        return self.ack(M.MAV_CMD_COMPONENT_ARM_DISARM)


def level_q(yaw_rad: float = 0.0):
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def custom_main(hb) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def custom_sub(hb) -> int:
    return (hb.custom_mode >> 24) & 0xFF
