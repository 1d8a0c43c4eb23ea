"""The simulator demo: N vehicles flown through takeoff, hover and landing over MAVLink.

Each scripted companion is a real MAVLink peer on its own UDP port: it reads the
parameters it depends on, streams attitude setpoints, switches to OFFBOARD, arms, climbs
with a PX4-style position loop, hovers, then lands with MAV_CMD_NAV_LAND and waits for
the auto-disarm. It stands in for the daemon until the flight stack exists.
"""

from __future__ import annotations

import asyncio
import enum
import time

import numpy as np

from flight.airframe import GRAVITY_MPS2
from flight.mavlink_io import COMPANION_COMPID, PX4_MAIN_OFFBOARD, DatagramParser, Encoder, mavlink
from sim.px4_control import PositionController, Px4Gains

M = mavlink


class Phase(enum.Enum):
    CONNECT = "connect"
    PREFLIGHT = "preflight"
    STREAM = "stream"
    OFFBOARD = "offboard"
    ARMING = "arming"
    CLIMB = "climb"
    HOVER = "hover"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


class ScriptedCompanion(asyncio.DatagramProtocol):
    def __init__(self, index: int, host: str, vehicle_port: int, *, alt_m: float, hover_s: float) -> None:
        self.index = index
        self.sysid = index + 1
        self.remote = (host, vehicle_port)
        self.enc = Encoder(self.sysid, COMPANION_COMPID)
        self.parser = DatagramParser()
        self.alt_m = alt_m
        self.hover_s = hover_s
        self.phase = Phase.CONNECT
        self.phase_since = time.monotonic()
        self.transport = None
        self.heartbeat = None
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.yaw = 0.0
        self.battery_pct = -1
        self.hover_thrust: float | None = None
        self.acks: dict[int, int] = {}
        self.ctrl = PositionController(1, 0.02, Px4Gains(), 0.5, GRAVITY_MPS2)
        self.note = ""
        self._ticks = 0

    # --- io --------------------------------------------------------------------------
    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        for m in self.parser.parse(data).messages:
            mid = m.get_msgId()
            if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                self.heartbeat = m
            elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self.pos = np.array([m.x, m.y, m.z])
                self.vel = np.array([m.vx, m.vy, m.vz])
            elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
                self.yaw = m.yaw
            elif mid == M.MAVLINK_MSG_ID_SYS_STATUS:
                self.battery_pct = m.battery_remaining
            elif mid == M.MAVLINK_MSG_ID_COMMAND_ACK:
                self.acks[m.command] = m.result
            elif mid == M.MAVLINK_MSG_ID_PARAM_VALUE:
                if m.param_id.rstrip("\x00") == "MPC_THR_HOVER":
                    self.hover_thrust = float(m.param_value)

    def error_received(self, exc) -> None:
        pass

    def send(self, msg) -> None:
        self.transport.sendto(self.enc.pack(msg), self.remote)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(cmd, None)
        self.send(M.MAVLink_command_long_message(self.sysid, 1, cmd, 0, *p))

    # --- state -----------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def main_mode(self) -> int:
        return (self.heartbeat.custom_mode >> 16) & 0xFF if self.heartbeat else -1

    def _to(self, phase: Phase, note: str = "") -> None:
        self.phase = phase
        self.phase_since = time.monotonic()
        self.note = note

    def _setpoint(self, target_ned: np.ndarray) -> None:
        hover = self.hover_thrust or 0.5
        self.ctrl.hover = hover
        q, thr = self.ctrl.update(self.pos[None], self.vel[None], target_ned[None], np.zeros((1, 3)),
                                  np.array([np.nan]), np.array([self.yaw if self.phase is not Phase.STREAM else 0.0]))
        if self.phase in (Phase.STREAM, Phase.OFFBOARD, Phase.ARMING):
            thr = np.array([0.0])  # on the ground: idle until armed
        self.send(M.MAVLink_set_attitude_target_message(int(time.monotonic() * 1000) & 0xFFFFFFFF, self.sysid, 1,
                                                        M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                                                        | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                                                        | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                                                        list(map(float, q[0])), 0.0, 0.0, 0.0, float(thr[0])))

    def tick(self) -> None:
        """Called at 50 Hz."""
        age = time.monotonic() - self.phase_since
        self._ticks += 1
        if self._ticks % 50 == 1:  # 1 Hz companion heartbeat
            self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        target = np.array([0.0, 0.0, -self.alt_m])
        ph = self.phase
        if ph is Phase.CONNECT:
            if self.heartbeat:
                self._to(Phase.PREFLIGHT)
        elif ph is Phase.PREFLIGHT:
            if self.hover_thrust is not None:
                self._to(Phase.STREAM, f"MPC_THR_HOVER {self.hover_thrust:.3f}")
            elif int(age * 50) % 25 == 0:
                self.send(M.MAVLink_param_request_read_message(self.sysid, 1, b"MPC_THR_HOVER", -1))
        elif ph is Phase.STREAM:
            self._setpoint(target)
            if age > 1.2:  # PX4 wants a setpoint stream before OFFBOARD
                self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)
                self._to(Phase.OFFBOARD)
        elif ph is Phase.OFFBOARD:
            self._setpoint(target)
            if self.main_mode == PX4_MAIN_OFFBOARD:
                self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                self._to(Phase.ARMING)
            elif age > 3:
                self._to(Phase.FAILED, "OFFBOARD refused")
        elif ph is Phase.ARMING:
            self._setpoint(target)
            if self.armed:
                self._to(Phase.CLIMB)
            elif self.acks.get(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) != 0 or age > 3:
                self._to(Phase.FAILED, "arming refused")
        elif ph is Phase.CLIMB:
            self._setpoint(target)
            if abs(self.pos[2] - target[2]) < 0.15 and abs(self.vel[2]) < 0.2:
                self._to(Phase.HOVER)
            elif age > 15:
                self._to(Phase.FAILED, "climb timed out")
        elif ph is Phase.HOVER:
            self._setpoint(target)
            if age > self.hover_s:
                self.command(M.MAV_CMD_NAV_LAND)
                self._to(Phase.LAND)
        elif ph is Phase.LAND:
            if not self.armed and age > 1.0:
                self._to(Phase.DONE, "landed and disarmed")
            elif age > 20:
                self._to(Phase.FAILED, "landing timed out")

    def status_row(self) -> str:
        hb = self.heartbeat
        mode = {3: "POSCTL", 4: "AUTO", 6: "OFFBOARD"}.get(self.main_mode, "?") if hb else "-"
        if hb and self.main_mode == 4:
            mode = {3: "HOLD", 6: "LAND"}.get((hb.custom_mode >> 24) & 0xFF, "AUTO")
        return (f"  {self.index:>2}  {self.phase.value:<9} {mode:<8} {'ARMED' if self.armed else 'disarmed':<8} "
                f"alt {-self.pos[2]:5.2f} m  vz {self.vel[2]:+5.2f} m/s  batt {self.battery_pct:>3}%  {self.note}")


async def run_demo(server, *, alt_m: float = 2.5, hover_s: float = 5.0, timeout_s: float = 60.0,
                   print_fn=print) -> tuple[bool, dict]:
    cfg = server.cfg
    loop = asyncio.get_running_loop()
    comps = []
    for i in range(cfg.vehicles):
        comp = ScriptedCompanion(i, cfg.host, cfg.bind_base_port + i, alt_m=alt_m, hover_s=hover_s)
        await loop.create_datagram_endpoint(lambda c=comp: c, local_addr=(cfg.host, cfg.send_base_port + i))
        comps.append(comp)
    stop = asyncio.Event()
    t0 = time.monotonic()

    def status(srv) -> None:
        sep = srv.world.separation.min_distance_m
        print_fn(f"t = {srv.world.now_s:5.1f} s   min separation so far {sep:5.2f} m (ground truth)")
        for c in comps:
            print_fn(c.status_row())

    async def script():
        try:
            while time.monotonic() - t0 < timeout_s * (1.0 / cfg.speed):
                for c in comps:
                    c.tick()
                if all(c.phase in (Phase.DONE, Phase.FAILED) for c in comps):
                    break
                await asyncio.sleep(0.02 / cfg.speed)
        finally:
            stop.set()

    task = asyncio.create_task(script())
    await server.run(stop=stop, on_status=status, status_period_s=1.0)
    await task
    status(server)
    for c in comps:
        if c.transport:
            c.transport.close()
    ok = all(c.phase is Phase.DONE for c in comps)
    return ok, {"vehicles": [{"id": c.index, "phase": c.phase.value, "note": c.note} for c in comps]}


