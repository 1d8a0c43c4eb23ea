"""PX4's COMMAND_ACK behaviour as data: one scripted matrix of commands x vehicle states x parameters (NaN
included), run over real MAVLink bytes against any autopilot.

``tools/px4_ack_matrix.py`` runs it against a real PX4 v1.16 SITL and writes what PX4 answered as a JSON
fixture (``tests/sim/fixtures/px4-v1.16-ack-matrix.json``); ``tests/sim/test_ack_matrix.py`` runs the same
script against the built-in simulator and compares answer by answer. So the simulator's ACKs are PX4's
recorded ones, not a reading of PX4's source.

Each step is (name, what it sends); the script's order sets the state each step meets: the boot
state (Hold, disarmed, no setpoints; armed in Hold on the ground and back), then with an
attitude-setpoint stream (thrust 0: the vehicle stays on the ground), OFFBOARD, armed on the
ground, disarmed again, Position mode. A step records every COMMAND_ACK for its command within
ACK_WINDOW_S (how many there are and their results: PX4 answers some commands twice) and the
armed state and mode of the first heartbeat after that window.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass

from flight.mavlink_io import COMPANION_COMPID, DatagramParser, Encoder, mavlink

M = mavlink
ACK_WINDOW_S = 1.0
NAN = math.nan
OFFBOARD_MAIN, POSCTL_MAIN = 6, 3
AUTO_MAIN, LOITER_SUB = 4, 3
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARM, MODE, LAND = M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_LAND
INTERVAL, REQUEST = M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE
RESULTS = {M.MAV_RESULT_ACCEPTED: "ACCEPTED", M.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
           M.MAV_RESULT_DENIED: "DENIED", M.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED", M.MAV_RESULT_FAILED: "FAILED",
           M.MAV_RESULT_IN_PROGRESS: "IN_PROGRESS"}


@dataclass(frozen=True)
class Step:
    name: str
    command: int = 0
    params: tuple[float, ...] = ()
    as_int: bool = False  # COMMAND_INT instead of COMMAND_LONG
    stream: bool | None = None  # start (True) or stop (False) the setpoint stream before sending, then settle


# the script: its order is the state each command meets (module docstring)
SCRIPT: tuple[Step, ...] = (
    Step("request_autopilot_version", REQUEST, (148,)),
    Step("request_autopilot_version_nan", REQUEST, (148, NAN, NAN, NAN, NAN, NAN, NAN)),
    Step("interval_attitude_quaternion_50hz", INTERVAL, (31, 20000)),
    Step("interval_attitude_quaternion_default", INTERVAL, (31, 0)),
    Step("interval_unknown_message", INTERVAL, (59999, 10000)),
    Step("unknown_command", 31337),
    Step("unknown_command_nan", 31337, (NAN,) * 7),
    Step("unknown_command_int", 31337, (), as_int=True),
    Step("arm_in_hold_at_boot", ARM, (1,)),
    Step("set_mode_offboard_armed_no_setpoints", MODE, (CUSTOM, OFFBOARD_MAIN, 0)),
    Step("disarm_in_hold", ARM, (0,)),
    Step("set_mode_unknown_custom", MODE, (CUSTOM, 99, 0)),
    Step("set_mode_all_nan", MODE, (NAN,) * 7),
    Step("set_mode_no_custom_flag", MODE, (0, OFFBOARD_MAIN, 0)),
    Step("disarm_when_disarmed", ARM, (0,)),
    Step("land_when_disarmed", LAND),
    Step("set_mode_offboard_no_setpoints", MODE, (CUSTOM, OFFBOARD_MAIN, 0)),
    Step("arm_offboard_no_setpoints", ARM, (1,)),
    Step("force_disarm_after_offboard_no_setpoints", ARM, (0, 21196)),
    Step("set_mode_offboard", MODE, (CUSTOM | 128, OFFBOARD_MAIN, 0), stream=True),
    Step("set_mode_offboard_int", MODE, (CUSTOM | 128, OFFBOARD_MAIN, 0), as_int=True),
    Step("arm_nan", ARM, (1, NAN, NAN, NAN, NAN, NAN, NAN)),
    Step("arm_when_armed", ARM, (1,)),
    Step("disarm_nan_on_ground", ARM, (0, NAN, NAN, NAN, NAN, NAN, NAN)),
    Step("arm", ARM, (1,)),
    Step("force_disarm", ARM, (0, 21196)),
    Step("set_mode_hold_disarmed", MODE, (CUSTOM, AUTO_MAIN, LOITER_SUB), stream=False),
    Step("set_mode_position", MODE, (CUSTOM, POSCTL_MAIN, 0)),
    Step("arm_position_mode_no_rc", ARM, (1,)),
    Step("force_disarm_after_position", ARM, (0, 21196)),
)


class UdpAutopilot:
    """A companion's side of one MAVLink link over UDP: bind ``local_port``, talk to ``remote_port``."""

    def __init__(self, host: str, local_port: int, remote_port: int, target: int = 1, sysid: int = 1,
                 compid: int = COMPANION_COMPID) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, local_port))
        self.sock.settimeout(0.05)
        self.remote = (host, remote_port)
        self.target = target
        self.enc = Encoder(sysid, compid)
        self.parser = DatagramParser()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stream: threading.Thread | None = None

    def send(self, msg) -> None:
        with self._lock:
            data = self.enc.pack(msg)
        self.sock.sendto(data, self.remote)

    def command(self, step: Step) -> None:
        p = list(step.params) + [0.0] * (7 - len(step.params))
        if step.as_int:
            x, y = (int(v) if math.isfinite(v) else 0 for v in p[4:6])
            self.send(M.MAVLink_command_int_message(self.target, 1, 0, step.command, 0, 0, *p[:4], x, y, p[6]))
        else:
            self.send(M.MAVLink_command_long_message(self.target, 1, step.command, 0, *p))

    def _messages(self, window_s: float):
        """Every message that arrives within ``window_s``."""
        end = time.monotonic() + window_s
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            yield from self.parser.parse(data).messages

    def acks(self, command: int, window_s: float) -> list[str]:
        return [RESULTS.get(m.result, str(m.result)) for m in self._messages(window_s)
                if m.get_type() == "COMMAND_ACK" and m.command == command]

    def heartbeat(self, timeout_s: float):
        """The autopilot's next HEARTBEAT, or None."""
        return next((m for m in self._messages(timeout_s)
                     if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.target), None)

    def wait_heartbeat(self, timeout_s: float) -> bool:
        return self.heartbeat(timeout_s) is not None

    def stream(self, on: bool, rate_hz: float = 50.0) -> None:
        """An attitude setpoint, level, thrust 0 (the vehicle stays on the ground) at ``rate_hz``, or stop it."""
        if self._stream is not None:
            self._stop.set()
            self._stream.join(2)
            self._stream = None
        if not on:
            return
        self._stop.clear()
        mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)

        def loop():
            while not self._stop.is_set():
                self.send(M.MAVLink_set_attitude_target_message(0, self.target, 1, mask, [1.0, 0.0, 0.0, 0.0],
                                                                0.0, 0.0, 0.0, 0.0))
                self._stop.wait(1.0 / rate_hz)

        self._stream = threading.Thread(target=loop, daemon=True)
        self._stream.start()

    def close(self) -> None:
        self.stream(False)
        self.sock.close()


def state_of(hb) -> str:
    """A HEARTBEAT as "armed"/"disarmed" and PX4's main.sub mode, e.g. "disarmed 6.0"."""
    if hb is None:
        return "no heartbeat"
    armed = "armed" if hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"
    return f"{armed} {(hb.custom_mode >> 16) & 0xFF}.{(hb.custom_mode >> 24) & 0xFF}"


def run_script(ap: UdpAutopilot, script: tuple[Step, ...] = SCRIPT, settle_s: float = 1.5,
               window_s: float = ACK_WINDOW_S) -> dict[str, dict]:
    """Every step's ACK results and the state the next heartbeat shows, by step name, in the script's order."""
    out: dict[str, dict] = {}
    try:
        for step in script:
            if step.stream is not None:
                ap.stream(step.stream)
                time.sleep(settle_s)  # PX4 wants a setpoint stream for a while before OFFBOARD
            ap.command(step)
            acks = ap.acks(step.command, window_s)  # reads everything until the window ends, heartbeats too
            out[step.name] = {"acks": acks, "state_after": state_of(ap.heartbeat(1.5))}
    finally:
        ap.stream(False)
    return out
