"""The whole simulator core: N vehicles' physics, PX4 inner loops, commanders and
MAVLink endpoints, disturbances and ground-truth metrics (sans-I/O).

Drive it with ``receive(i, datagram, now_s)``, ``advance(now_s)`` and ``poll(now_s)``;
``now_s`` is simulation time in seconds from boot. The asyncio adapter in
``sim.server`` is the only place with sockets and clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight import quaternion as quat
from flight.airframe import SIH_QUADX, Airframe
from sim.commander import Commander, Control, Px4Params
from sim.config import SimConfig
from sim.land_detector import LandInputs
from sim.mavlink_endpoint import VehicleEndpoint
from sim.physics import QuadPhysics
from sim.px4_control import Allocator, PositionController, Px4Gains, RateController, attitude_control
from sim.realism import ESTIMATOR_PROFILES, Battery, EstimatorDrift, Wind

EARTH_RADIUS_M = 6371000.0
HOLD_BRAKE_MPS2 = 3.0  # Hold: stop point assumes this deceleration
COMMANDER_PERIOD_S = 0.01


@dataclass
class SeparationStats:
    """Minimum pairwise ground-truth distance, checked at every physics step."""

    threshold_m: float
    min_distance_m: float = math.inf
    min_pair: tuple[int, int] = (-1, -1)
    min_time_s: float = math.nan
    violation_steps: int = 0
    steps: int = 0

    def as_dict(self) -> dict:
        return {
            "threshold_m": self.threshold_m,
            "min_distance_m": None if math.isinf(self.min_distance_m) else self.min_distance_m,
            "min_pair": list(self.min_pair),
            "min_time_s": None if math.isnan(self.min_time_s) else self.min_time_s,
            "violation_steps": self.violation_steps,
            "steps": self.steps,
        }


class SimWorld:
    def __init__(self, cfg: SimConfig, airframe: Airframe = SIH_QUADX, gains: Px4Gains | None = None) -> None:
        gains = gains or Px4Gains()
        self.cfg = cfg
        self.airframe = airframe
        self.gains = gains
        n = self.n = cfg.vehicles
        self.dt_s = 1.0 / cfg.physics_hz
        self.now_s = 0.0
        self.steps = 0
        spawn_ne = np.array(cfg.spawn_points_ne_m(), dtype=float)
        self.spawn_ned_m = np.concatenate([spawn_ne, np.zeros((n, 1))], axis=1)
        yaw0 = np.full(n, math.radians(cfg.spawn_yaw_deg))
        self.physics = QuadPhysics(airframe, n, self.dt_s, drag=cfg.drag, spawn_ned_m=self.spawn_ned_m, yaw_rad=yaw0)
        self._ctrl_every = int(round(cfg.physics_hz / cfg.control_hz))
        dt_ctrl = self.dt_s * self._ctrl_every
        self.rate_ctrl = RateController(n, dt_ctrl, gains)
        self.pos_ctrl = PositionController(n, dt_ctrl, gains, airframe.hover_thrust_norm, airframe.gravity_mps2)
        self._kernel = None
        if cfg.engine == "casadi":
            from sim.kernel import TickKernel

            self._kernel = TickKernel(airframe, gains, n, physics_dt_s=self.dt_s, substeps=self._ctrl_every,
                                      drag=cfg.drag, compile=cfg.compile_kernel)
        self._saturated = np.zeros(n, dtype=bool)
        self._wind_now = np.zeros((n, 3))
        self.allocator = Allocator(airframe)
        rz = cfg.realism
        root = np.random.SeedSequence(rz.seed)
        seeds = root.spawn(n + 1)
        self.wind = Wind(rz, n, np.random.default_rng(seeds[0]))
        self.battery = Battery(rz, n)
        self.est_drift = EstimatorDrift(ESTIMATOR_PROFILES[rz.estimator if rz.enabled else "mocap"], n,
                                        np.random.default_rng(seeds[0].spawn(1)[0]))
        self.telemetry_latency_s = rz.telemetry_latency_s if rz.enabled else 0.0
        self.pos_noise_m = rz.pos_noise_m if rz.enabled else 0.0
        self.vel_noise_mps = rz.vel_noise_mps if rz.enabled else 0.0
        self.params = [Px4Params.defaults(failsafe_action=cfg.failsafe_action,
                                          offboard_loss_s=cfg.offboard_loss_timeout_s,
                                          hover_thrust_norm=airframe.hover_thrust_norm) for _ in range(n)]
        self.commanders = [Commander(p) for p in self.params]
        self.endpoints = [VehicleEndpoint(_OwnVehicle(self, i), self.commanders[i],
                                          np.random.default_rng(seeds[i + 1])) for i in range(n)]
        # offboard setpoints
        self.sp_q = np.tile(quat.from_euler(0.0, 0.0, 0.0), (n, 1))
        self.sp_rates = np.zeros((n, 3))
        self.sp_thrust = np.zeros(n)
        self.sp_use_rates = np.zeros(n, dtype=bool)
        self.setpoints_accepted = np.zeros(n, dtype=np.int64)
        self.thrust_flown = np.zeros(n)  # the collective thrust the inner loops flew last tick (land detector)
        # Hold / Land targets
        self.hold_pos = self.spawn_ned_m.copy()
        self.hold_yaw = yaw0.copy()
        self.home_ned = self.spawn_ned_m.copy()
        self._control = [Control.OFF] * n
        self._sat_pos = np.zeros((n, 3), dtype=bool)  # rate-loop saturation flags from the last allocation
        self._sat_neg = np.zeros((n, 3), dtype=bool)
        self._codes = np.zeros(n, dtype=np.int8)
        # ground-truth metrics
        self.separation = SeparationStats(cfg.separation_threshold_m)
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self.airborne_steps = np.zeros(n, dtype=np.int64)
        self.max_touchdown_speed_mps = np.zeros(n)
        self._iu, self._ju = np.triu_indices(n, 1)
        self._rpy_step = -1
        self._next_commander_s = 0.0
        self._rpy = np.zeros((n, 3))
        self.events: list[tuple[float, int, str]] = []

    # --- views for endpoints and tests (ground truth) ---------------------------------
    @property
    def truth(self):
        return self.physics.state

    def q_nb(self, i: int) -> np.ndarray:
        return self.physics.state.q_nb[i]

    def euler_rpy(self, i: int) -> np.ndarray:
        """ZYX Euler angles of vehicle i, computed for all vehicles once per physics step."""
        if self._rpy_step != self.steps:
            self._rpy = quat.to_euler(self.physics.state.q_nb)
            self._rpy_step = self.steps
        return self._rpy[i]

    def rates_frd(self, i: int) -> np.ndarray:
        return self.physics.state.rate_frd_radps[i]

    def local_pos_ned(self, i: int) -> np.ndarray:
        """Position relative to the vehicle's spawn point (its EKF origin), as PX4 SITL reports."""
        return self.physics.state.pos_ned_m[i] - self.spawn_ned_m[i]

    def vel_ned(self, i: int) -> np.ndarray:
        return self.physics.state.vel_ned_mps[i]

    def home_local_ned(self, i: int) -> np.ndarray:
        return self.home_ned[i] - self.spawn_ned_m[i]

    def local_to_geodetic(self, i: int, local_ned: np.ndarray) -> tuple[float, float, float]:
        o = self.cfg.origin
        swarm = self.spawn_ned_m[i] + local_ned
        lat = o.lat_deg + math.degrees(swarm[0] / EARTH_RADIUS_M)
        lon = o.lon_deg + math.degrees(swarm[1] / (EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg))))
        return lat, lon, o.alt_m - float(swarm[2])

    # --- inputs ----------------------------------------------------------------------
    def receive(self, i: int, data: bytes, now_s: float) -> None:
        self.endpoints[i].receive(data, now_s)

    def set_offboard_setpoint(self, i: int, now_s: float, q: np.ndarray | None, rates: np.ndarray,
                              thrust: float) -> None:
        if q is not None:
            self.sp_q[i] = q
            self.sp_use_rates[i] = False
        else:
            self.sp_rates[i] = rates
            self.sp_use_rates[i] = True
        self.sp_thrust[i] = thrust
        self.setpoints_accepted[i] += 1
        self.commanders[i].on_setpoint(now_s)

    def on_armed(self, i: int) -> None:
        self.home_ned[i] = self.physics.state.pos_ned_m[i]
        self.rate_ctrl.reset(np.arange(self.n) == i)
        self.pos_ctrl.reset(np.arange(self.n) == i)

    # --- time ------------------------------------------------------------------------
    def advance(self, now_s: float) -> None:
        """Run control ticks (each ``physics_hz / control_hz`` physics steps) up to ``now_s``."""
        tick_s = self.dt_s * self._ctrl_every
        if self.now_s + tick_s > now_s + 1e-12:
            return
        if self.now_s >= self._next_commander_s:  # PX4's commander runs at 100 Hz
            self._next_commander_s = self.now_s + COMMANDER_PERIOD_S - 1e-9
            self._update_commanders()
        while self.now_s + tick_s <= now_s + 1e-12:
            self._tick()

    def poll(self, now_s: float) -> list[tuple[int, bytes]]:
        out = []
        for i, ep in enumerate(self.endpoints):
            for d in ep.poll(now_s):
                out.append((i, d))
        return out

    def _update_commanders(self) -> None:
        on_ground = self.physics.state.on_ground
        s = self.physics.state
        af = self.airframe
        force = s.motor_norm.sum(axis=1) * af.motor_thrust_max_n / af.mass_kg
        rate_xy = np.hypot(s.rate_frd_radps[:, 0], s.rate_frd_radps[:, 1])
        for i, c in enumerate(self.commanders):
            v = s.vel_ned_mps[i]
            land = LandInputs(armed=c.armed, thrust_norm=float(self.thrust_flown[i]),
                              vel_ned_mps=(float(v[0]), float(v[1]), float(v[2])), rate_xy_radps=float(rate_xy[i]),
                              specific_force_mps2=af.gravity_mps2 if on_ground[i] else float(force[i]),
                              climb_rate_control=c.climb_rate_control(), descent_commanded=c.control() is Control.LAND)
            c.update(self.now_s, bool(on_ground[i]), land)
            if c.events:
                self.events.extend((t, i, text) for t, text in c.events)
                c.events.clear()
            mode = c.control()
            if mode is not self._control[i]:
                if mode is Control.HOLD or mode is Control.LAND:
                    v = s.vel_ned_mps[i]
                    stop = v * np.linalg.norm(v) / (2.0 * HOLD_BRAKE_MPS2)
                    self.hold_pos[i] = s.pos_ned_m[i] + self.est_drift.position_error[i] + stop  # in the estimate
                    self.hold_yaw[i] = quat.to_euler(s.q_nb[i])[2]
                self._control[i] = mode
        self._codes = np.array([_CODE[m] for m in self._control], dtype=np.int8)

    def _tick(self) -> None:
        """One control tick: PX4 inner loops, then ``substeps`` physics steps."""
        s = self.physics.state
        codes = self._codes
        powered = codes >= _CODE[Control.IDLE]
        q_sp, thrust = self._attitude_setpoints()
        dt_ctrl = self.dt_s * self._ctrl_every
        self._wind_now = self.wind.step(dt_ctrl)
        self.est_drift.step(dt_ctrl)
        self.battery.step(s.motor_norm.sum(axis=1) * self.airframe.motor_thrust_max_n, powered, dt_ctrl)
        if self._kernel is not None:
            self._tick_kernel(q_sp, thrust)
        else:
            self._tick_numpy(q_sp, thrust, powered)

    def _attitude_setpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """Offboard setpoints, with Hold/Land replaced by the position controller's output."""
        s = self.physics.state
        codes = self._codes
        q_sp, thrust = self.sp_q, self.sp_thrust
        auto = (codes == _CODE[Control.HOLD]) | (codes == _CODE[Control.LAND])
        if np.any(auto):
            land = codes == _CODE[Control.LAND]
            vz = np.where(land, self.gains.land_speed_mps, np.nan)
            # PX4's Hold and Land fly its *estimate*: with a wandering bias, a vehicle held on the ground in Hold
            # can lift off (as seen on PX4 SIH)
            d = self.est_drift
            est_pos, est_vel = s.pos_ned_m + d.position_error, s.vel_ned_mps + d.velocity_error
            q_auto, thr_auto = self.pos_ctrl.update(est_pos, est_vel, self.hold_pos,
                                                    np.zeros((self.n, 3)), vz, self.hold_yaw)
            # PX4's position controller on ground contact (or before take-off) flies an empty setpoint with
            # a large downward acceleration: level, minimum thrust (what lets its land detector finish)
            contact = auto & np.array([c.detector.ground_contact for c in self.commanders])
            if np.any(contact):
                thr_auto = np.where(contact, self.gains.thr_min, thr_auto)
                level = np.array([quat.from_euler(0.0, 0.0, y) for y in self.hold_yaw])
                q_auto = np.where(contact[:, None], level, q_auto)
            q_sp = np.where(auto[:, None], q_auto, q_sp)
            thrust = np.where(auto, thr_auto, thrust)
        self.thrust_flown = np.where(codes == _CODE[Control.IDLE], 0.0,
                                     np.where(codes >= _CODE[Control.OFFBOARD], thrust, 0.0))
        return q_sp, thrust

    def _tick_numpy(self, q_sp: np.ndarray, thrust: np.ndarray, powered: np.ndarray) -> None:
        """Reference implementation (sim.px4_control + sim.physics)."""
        s = self.physics.state
        codes = self._codes
        use_rates = self.sp_use_rates & (codes == _CODE[Control.OFFBOARD])
        rate_sp = attitude_control(s.q_nb, q_sp, self.gains)
        rate_sp = np.where(use_rates[:, None], self.sp_rates, rate_sp)
        thrust = np.where(codes == _CODE[Control.IDLE], 0.0, thrust)
        # the rate loop's saturation flags come from the previous allocation
        torque = self.rate_ctrl.update(s.rate_frd_radps, rate_sp, s.on_ground | ~powered, self._sat_pos,
                                       self._sat_neg)
        motors, achieved = self.allocator.allocate(torque, thrust)
        self._sat_pos = achieved < torque - 1e-6
        self._sat_neg = achieved > torque + 1e-6
        motors[~powered] = 0.0
        saturated = powered & np.any((motors <= 0.0) | (motors >= 1.0), axis=1)
        for _ in range(self._ctrl_every):
            self.physics.step(motors, self._wind_now)
            self._after_physics_step(s.pos_ned_m, s.on_ground, saturated, self.physics.last_touchdown_speed_mps)

    def _tick_kernel(self, q_sp: np.ndarray, thrust: np.ndarray) -> None:
        """The same tick as one CasADi call (sim.kernel)."""
        s = self.physics.state
        rc = self.rate_ctrl
        x = self._kernel.inp
        x[0:3] = s.pos_ned_m.T
        x[3:6] = s.vel_ned_mps.T
        x[6:10] = s.q_nb.T
        x[10:13] = s.rate_frd_radps.T
        x[13:17] = s.motor_norm.T
        x[17] = s.on_ground
        x[18:21] = rc.integral.T
        x[21:24] = rc._prev_rate.T
        x[24:27] = rc._ang_acc.T
        x[27:30] = self._sat_pos.T
        x[30:33] = self._sat_neg.T
        x[33] = self._codes
        x[34:38] = q_sp.T
        x[38:41] = self.sp_rates.T
        x[41] = self.sp_use_rates
        x[42] = thrust
        x[43:46] = self._wind_now.T
        y = self._kernel()
        s.pos_ned_m = y[0:3].T.copy()
        s.vel_ned_mps = y[3:6].T.copy()
        s.q_nb = y[6:10].T.copy()
        s.rate_frd_radps = y[10:13].T.copy()
        s.motor_norm = y[13:17].T.copy()
        s.on_ground = y[17] > 0.5
        rc.integral = y[18:21].T.copy()
        rc._prev_rate = y[21:24].T.copy()
        rc._ang_acc = y[24:27].T.copy()
        self._sat_pos = y[27:30].T > 0.5
        self._sat_neg = y[30:33].T > 0.5
        saturated = y[37] > 0.5
        base = 38
        for k in range(self._ctrl_every):
            r = base + 4 * k
            self._after_physics_step(y[r:r + 3].T, y[r + 3] > 0.5, saturated, None)
        touch = y[base + 4 * self._ctrl_every]
        if touch.any():
            np.maximum(self.max_touchdown_speed_mps, touch, out=self.max_touchdown_speed_mps)

    def _after_physics_step(self, pos: np.ndarray, on_ground: np.ndarray, saturated: np.ndarray,
                            touchdown_mps: np.ndarray | None) -> None:
        self.steps += 1
        self.now_s = self.steps * self.dt_s
        airborne = ~on_ground
        self.airborne_steps += airborne
        self.saturated_steps += airborne & saturated
        if touchdown_mps is not None and touchdown_mps.any():
            np.maximum(self.max_touchdown_speed_mps, touchdown_mps, out=self.max_touchdown_speed_mps)
        self._check_separation(pos)

    def _check_separation(self, p: np.ndarray) -> None:
        sep = self.separation
        sep.steps += 1
        if self.n < 2:
            return
        d2 = np.sum((p[self._iu] - p[self._ju]) ** 2, axis=1)
        k = int(np.argmin(d2))
        dmin = math.sqrt(float(d2[k]))
        if dmin < sep.threshold_m:
            sep.violation_steps += 1
        if dmin < sep.min_distance_m:
            sep.min_distance_m = dmin
            sep.min_pair = (int(self._iu[k]), int(self._ju[k]))
            sep.min_time_s = self.now_s

    # --- reporting -------------------------------------------------------------------
    def bad_input_counts(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for ep in self.endpoints:
            for k, v in ep.bad.counts.items():
                total[k] = total.get(k, 0) + v
        return total

    def summary(self) -> dict:
        air = np.maximum(self.airborne_steps, 1)
        return {
            "vehicles": self.n,
            "sim_time_s": self.now_s,
            "physics_hz": self.cfg.physics_hz,
            "separation": self.separation.as_dict(),
            "motor_saturation_fraction": (self.saturated_steps / air).round(5).tolist(),
            "airborne_time_s": (self.airborne_steps * self.dt_s).round(3).tolist(),
            "max_touchdown_speed_mps": self.max_touchdown_speed_mps.round(3).tolist(),
            "setpoints_accepted": self.setpoints_accepted.tolist(),
            "bad_input": self.bad_input_counts(),
            "final_state": [
                {"id": i, "armed": c.armed, "mode": c.nav_state.value, "landed": c.landed,
                 "pos_ned_m": self.physics.state.pos_ned_m[i].round(3).tolist(),
                 "battery_remaining": round(float(self.battery.remaining()[i]), 4)}
                for i, c in enumerate(self.commanders)
            ],
        }


_CODE = {Control.OFF: 0, Control.IDLE: 1, Control.OFFBOARD: 2, Control.HOLD: 3, Control.LAND: 4}


class _OwnVehicle:
    """``sim.mavlink_endpoint.OwnVehicle``: vehicle ``index`` of ``world``, the only part of it its endpoint sees.
    Everything is read at the call (the physics and the battery replace their arrays every step)."""

    __slots__ = ("_w", "index", "sysid", "signing_key_hex", "params", "battery_cells")

    def __init__(self, world: SimWorld, index: int) -> None:
        self._w, self.index = world, index
        self.sysid = world.cfg.first_sysid + index
        self.signing_key_hex = world.cfg.mavlink_signing_key
        self.params = world.params[index]
        self.battery_cells = world.battery.cells

    @property
    def now_s(self) -> float:
        return self._w.now_s

    @property
    def telemetry_latency_s(self) -> float:
        return self._w.telemetry_latency_s

    @property
    def pos_noise_m(self) -> float:
        return self._w.pos_noise_m

    @property
    def vel_noise_mps(self) -> float:
        return self._w.vel_noise_mps

    def q_nb(self) -> np.ndarray:
        return self._w.q_nb(self.index)

    def euler_rpy(self) -> np.ndarray:
        return self._w.euler_rpy(self.index)

    def rates_frd(self) -> np.ndarray:
        return self._w.rates_frd(self.index)

    def local_pos_ned(self) -> np.ndarray:
        return self._w.local_pos_ned(self.index)

    def vel_ned(self) -> np.ndarray:
        return self._w.vel_ned(self.index)

    def estimate_error(self) -> tuple[np.ndarray, np.ndarray]:
        d = self._w.est_drift
        return d.position_error[self.index], d.velocity_error[self.index]

    def battery(self) -> tuple[float, float, float, float]:
        b, i = self._w.battery, self.index
        return float(b.remaining()[i]), float(b.voltage_v()[i]), float(b.current_a[i]), float(b.consumed_mah[i])

    def home_local_ned(self) -> np.ndarray:
        return self._w.home_local_ned(self.index)

    def local_to_geodetic(self, local_ned: np.ndarray) -> tuple[float, float, float]:
        return self._w.local_to_geodetic(self.index, local_ned)

    def set_offboard_setpoint(self, now_s: float, q: np.ndarray | None, rates: np.ndarray, thrust: float) -> None:
        self._w.set_offboard_setpoint(self.index, now_s, q, rates, thrust)

    def on_armed(self) -> None:
        self._w.on_armed(self.index)
