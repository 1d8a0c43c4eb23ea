"""Rigid-body quadrotor physics, sans-I/O and vectorized over N vehicles.

NED world, FRD body (docs/design.md §3), PX4 SIH quad-x motor and drag model (§4):
    p' = v
    v' = g e3 - (T/m) R(q) e3 - (k_dv/m) (v - wind)
    q' = 1/2 q (x) [0, w]
    w' = J^-1 (tau - w x J w - k_dw w)
    u' = (u_sp - u) / tau_motor,  u in [0, 1]

Integration is semi-implicit Euler at a fixed step (>= 500 Hz), the motor lag is
discretized exactly and the attitude is advanced with the exponential map, so the
quaternion stays unit. The ground is the plane z = 0 of the swarm frame: a vehicle
resting on it is held there, level at its heading, until its thrust exceeds its weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight import quaternion as quat
from flight.airframe import Airframe

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass
class RigidBodyState:
    """Mutable state arrays owned by :class:`QuadPhysics` (ground truth)."""

    pos_ned_m: np.ndarray  # (N, 3)
    vel_ned_mps: np.ndarray  # (N, 3)
    q_nb: np.ndarray  # (N, 4)
    rate_frd_radps: np.ndarray  # (N, 3)
    motor_norm: np.ndarray  # (N, 4) actual (lagged) motor commands
    on_ground: np.ndarray  # (N,) bool
    accel_ned_mps2: np.ndarray  # (N, 3) last step's acceleration

    def copy(self) -> RigidBodyState:
        return RigidBodyState(*(np.array(getattr(self, f)) for f in self.__dataclass_fields__))


class QuadPhysics:
    def __init__(self, airframe: Airframe, n_vehicles: int, dt_s: float, *, drag: bool = True,
                 spawn_ned_m: np.ndarray | None = None, yaw_rad: np.ndarray | None = None) -> None:
        if n_vehicles < 1:
            raise ValueError("need at least one vehicle")
        if not (0.0 < dt_s <= 1.0 / 500.0 + 1e-12):
            raise ValueError(f"physics step must be in (0, 2 ms] (>= 500 Hz), got {dt_s} s")
        self.airframe = airframe
        self.n = n_vehicles
        self.dt_s = dt_s
        self._k_dv = airframe.drag_linear_n_per_mps if drag else 0.0
        self._k_dw = airframe.drag_angular_nm_per_radps if drag else 0.0
        self._inertia = airframe.inertia_diag()
        self._mixer = airframe.mixer_matrix()  # rows: thrust, tau_x, tau_y, tau_z
        self._motor_alpha = 1.0 - math.exp(-dt_s / airframe.motor_time_constant_s)
        pos = np.zeros((n_vehicles, 3)) if spawn_ned_m is None else np.array(spawn_ned_m, dtype=float)
        yaw = np.zeros(n_vehicles) if yaw_rad is None else np.asarray(yaw_rad, dtype=float)
        on_ground = pos[:, 2] >= 0.0
        pos[:, 2] = np.minimum(pos[:, 2], 0.0)
        self.state = RigidBodyState(
            pos_ned_m=pos,
            vel_ned_mps=np.zeros((n_vehicles, 3)),
            q_nb=quat.from_euler(np.zeros(n_vehicles), np.zeros(n_vehicles), yaw),
            rate_frd_radps=np.zeros((n_vehicles, 3)),
            motor_norm=np.zeros((n_vehicles, 4)),
            on_ground=on_ground,
            accel_ned_mps2=np.zeros((n_vehicles, 3)),
        )
        self.last_touchdown_speed_mps = np.zeros(n_vehicles)

    def step(self, motor_cmd_norm: np.ndarray, wind_ned_mps: np.ndarray | None = None) -> None:
        s = self.state
        af = self.airframe
        cmd = np.minimum(np.maximum(motor_cmd_norm, 0.0), 1.0)
        cmd[np.isnan(cmd)] = 0.0
        s.motor_norm += (cmd - s.motor_norm) * self._motor_alpha
        wrench = s.motor_norm @ self._mixer.T  # (N, 4): thrust, tau_x, tau_y, tau_z
        thrust_n = wrench[:, 0]

        airspeed = s.vel_ned_mps if wind_ned_mps is None else s.vel_ned_mps - wind_ned_mps
        z_b = quat.body_z_ned(s.q_nb)
        acc = z_b * (-thrust_n / af.mass_kg)[:, None]
        acc[:, 2] += af.gravity_mps2
        if self._k_dv:
            acc -= (self._k_dv / af.mass_kg) * airspeed

        w = s.rate_frd_radps
        jw = w * self._inertia
        gyro = np.empty_like(w)  # w x Jw
        gyro[:, 0] = w[:, 1] * jw[:, 2] - w[:, 2] * jw[:, 1]
        gyro[:, 1] = w[:, 2] * jw[:, 0] - w[:, 0] * jw[:, 2]
        gyro[:, 2] = w[:, 0] * jw[:, 1] - w[:, 1] * jw[:, 0]
        w_dot = (wrench[:, 1:] - gyro - self._k_dw * w) / self._inertia

        dt = self.dt_s
        ground = s.on_ground
        any_ground = bool(ground.any())
        if any_ground:
            # PX4 SIH's ground (sih.cpp): while the net force points down it cancels every force, so a grounded
            # vehicle stays put, tilted or not, and lifts off only when its thrust beats gravity (acc pointing
            # up); it turns freely under its torques
            hold = ground & (acc[:, 2] >= 0.0)
            acc[hold] = 0.0
        s.rate_frd_radps = w + w_dot * dt
        s.q_nb = quat.normalize(quat.multiply(s.q_nb, quat.exp_map(s.rate_frd_radps * dt)))
        v_new = s.vel_ned_mps + acc * dt
        s.vel_ned_mps = v_new
        s.pos_ned_m = s.pos_ned_m + v_new * dt
        s.accel_ned_mps2 = acc

        below = s.pos_ned_m[:, 2] >= 0.0
        if any_ground or below.any():
            touch = below & ~ground
            rest = below | (ground & hold) if any_ground else below
            self.last_touchdown_speed_mps = np.where(touch, np.linalg.norm(v_new, axis=1), 0.0)
            # a touchdown stops the vehicle in one step, as SIH's does; attitude and rates stay its own
            s.pos_ned_m[rest, 2] = 0.0
            s.vel_ned_mps[rest] = 0.0
            s.accel_ned_mps2[rest] = 0.0
            s.on_ground = rest
        elif self.last_touchdown_speed_mps.any():
            self.last_touchdown_speed_mps = np.zeros(self.n)
