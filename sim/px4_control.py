"""PX4 v1.16 multicopter inner loops, vectorized over N vehicles (sans-I/O).

Structure and default gains follow PX4's mc_att_control (quaternion attitude P with
reduced-attitude priority and MC_YAW_WEIGHT), mc_rate_control (rate PID with the
integrator anti-windup and the D term on filtered angular acceleration) and the
sequential-desaturation control allocator with airmode off (collective thrust is only
ever reduced, roll/pitch keep priority, yaw is mixed last). A simple cascaded position
controller stands in for PX4's mc_pos_control in Hold and Land.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight import quaternion as quat
from flight.airframe import Airframe

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Px4Gains:
    """PX4 v1.16 defaults (MC_* and MPC_* parameters)."""

    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    rate_max_radps: tuple[float, float, float] = (math.radians(220.0), math.radians(220.0), math.radians(200.0))
    rate_p: tuple[float, float, float] = (0.15, 0.15, 0.2)
    rate_i: tuple[float, float, float] = (0.2, 0.2, 0.1)
    rate_d: tuple[float, float, float] = (0.003, 0.003, 0.0)
    rate_ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_k: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rate_int_lim: tuple[float, float, float] = (0.3, 0.3, 0.3)
    dgyro_cutoff_hz: float = 30.0  # IMU_DGYRO_CUTOFF
    # position control (mc_pos_control)
    xy_p: float = 0.95
    z_p: float = 1.0
    xy_vel_p: float = 1.8
    xy_vel_i: float = 0.4
    xy_vel_d: float = 0.2
    z_vel_p: float = 4.0
    z_vel_i: float = 2.0
    xy_vel_max_mps: float = 5.0  # MPC_XY_CRUISE
    z_vel_max_up_mps: float = 3.0
    z_vel_max_dn_mps: float = 1.5
    land_speed_mps: float = 0.7  # MPC_LAND_SPEED
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0


def normalized_allocation(airframe: Airframe) -> np.ndarray:
    """PX4's normalized mix (4 motors x [roll, pitch, yaw, thrust]).

    The pseudo-inverse of the effectiveness matrix with PX4's column normalization:
    roll and pitch share one scale so that a unit command gives sqrt(n/2)-normalized
    columns, yaw is scaled by its largest entry, thrust to 1 per motor.
    """
    eff = airframe.mixer_matrix()[[1, 2, 3, 0], :]  # rows: tau_x, tau_y, tau_z, thrust
    mix = np.linalg.pinv(eff)  # (4 motors, 4 axes)
    nz_r = np.count_nonzero(np.abs(mix[:, 0]) > 1e-3)
    nz_p = np.count_nonzero(np.abs(mix[:, 1]) > 1e-3)
    s_r = math.sqrt(np.sum(mix[:, 0] ** 2) / (nz_r / 2.0))
    s_p = math.sqrt(np.sum(mix[:, 1] ** 2) / (nz_p / 2.0))
    s_rp = max(s_r, s_p)
    out = mix.copy()
    out[:, 0] /= s_rp
    out[:, 1] /= s_rp
    out[:, 2] /= np.max(mix[:, 2])
    out[:, 3] /= np.mean(mix[:, 3])
    return out


def attitude_control(q: np.ndarray, q_sp: np.ndarray, gains: Px4Gains) -> np.ndarray:
    """PX4 AttitudeControl::update: body-rate setpoints (N, 3) from attitude error."""
    e_z = quat.body_z_ned(q)
    e_z_d = quat.body_z_ned(q_sp)
    qd_red = quat.from_two_vectors(e_z, e_z_d)
    degenerate = (np.abs(qd_red[:, 1]) > 1 - 1e-5) | (np.abs(qd_red[:, 2]) > 1 - 1e-5)
    qd_red = np.where(degenerate[:, None], q_sp, quat.multiply(qd_red, q))
    q_mix = quat.canonical(quat.multiply(quat.conjugate(qd_red), q_sp))
    yw = gains.yaw_weight
    q_yaw = np.zeros_like(q_mix)
    q_yaw[:, 0] = np.cos(yw * np.arccos(np.minimum(np.maximum(q_mix[:, 0], -1.0), 1.0)))
    q_yaw[:, 3] = np.sin(yw * np.arcsin(np.minimum(np.maximum(q_mix[:, 3], -1.0), 1.0)))
    qd = quat.multiply(qd_red, q_yaw)
    qe = quat.canonical(quat.multiply(quat.conjugate(q), qd))
    rate_sp = 2.0 * qe[:, 1:] * np.asarray(gains.att_p)
    lim = np.asarray(gains.rate_max_radps)
    return np.minimum(np.maximum(rate_sp, -lim), lim)


class RateController:
    """PX4 RateControl with per-vehicle integrator state."""

    def __init__(self, n: int, dt_s: float, gains: Px4Gains) -> None:
        self.g = gains
        self.dt_s = dt_s
        self.integral = np.zeros((n, 3))
        self._prev_rate = np.zeros((n, 3))
        self._ang_acc = np.zeros((n, 3))
        rc = 1.0 / (2.0 * math.pi * gains.dgyro_cutoff_hz)
        self._lpf_alpha = dt_s / (rc + dt_s)
        self._k = np.asarray(gains.rate_k)
        self._p = np.asarray(gains.rate_p)
        self._i = np.asarray(gains.rate_i)
        self._d = np.asarray(gains.rate_d)
        self._ff = np.asarray(gains.rate_ff)
        self._lim = np.asarray(gains.rate_int_lim)

    def reset(self, mask: np.ndarray) -> None:
        self.integral[mask] = 0.0

    def update(self, rate: np.ndarray, rate_sp: np.ndarray, landed: np.ndarray,
               sat_pos: np.ndarray, sat_neg: np.ndarray) -> np.ndarray:
        raw_acc = (rate - self._prev_rate) / self.dt_s
        self._prev_rate = rate.copy()
        self._ang_acc += (raw_acc - self._ang_acc) * self._lpf_alpha
        err = rate_sp - rate
        torque = self._k * (self._p * err + self.integral - self._d * self._ang_acc) + self._ff * rate_sp
        # integrator: frozen in the saturated direction, faded for large errors, off when landed
        e = np.where(sat_pos, np.minimum(err, 0.0), err)
        e = np.where(sat_neg, np.maximum(e, 0.0), e)
        i_factor = np.maximum(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
        new_int = np.minimum(np.maximum(self.integral + i_factor * self._k * self._i * e * self.dt_s, -self._lim),
                             self._lim)
        self.integral = np.where(landed[:, None], self.integral, new_int)
        return np.minimum(np.maximum(torque, -1.0), 1.0)


def _desat_gain(d: np.ndarray, u: np.ndarray, u_max: float) -> np.ndarray:
    """PX4 computeDesaturationGain for each vehicle: u (N, 4), desaturation vector d (4,)."""
    active = np.abs(d) > 1e-7
    safe_d = np.where(active, d, 1.0)
    k_lo = np.where(active & (u < 0.0), (0.0 - u) / safe_d, 0.0)
    k_hi = np.where(active & (u > u_max), (u_max - u) / safe_d, 0.0)
    k = k_lo + k_hi  # at most one is non-zero per entry
    return np.minimum(k.min(axis=1), 0.0) + np.maximum(k.max(axis=1), 0.0)


def _desaturate(u: np.ndarray, d: np.ndarray, *, reduce_only: bool = False, u_max: float = 1.0) -> np.ndarray:
    g = _desat_gain(d, u, u_max)
    if reduce_only:
        g = np.minimum(g, 0.0)
    u = u + g[:, None] * d
    g = 0.5 * _desat_gain(d, u, u_max)
    if reduce_only:
        g = np.minimum(g, 0.0)
    return u + g[:, None] * d


class Allocator:
    """Sequential desaturation with airmode disabled (PX4 ControlAllocationSequentialDesaturation)."""

    def __init__(self, airframe: Airframe) -> None:
        self.mix = normalized_allocation(airframe)  # motors x [roll, pitch, yaw, thrust]
        self._unmix = np.linalg.pinv(self.mix)  # [roll, pitch, yaw, thrust] x motors

    def allocate(self, torque_norm: np.ndarray, thrust_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns (motor commands (N, 4) in [0, 1], achieved normalized torque (N, 3))."""
        col_r, col_p, col_y, col_t = self.mix[:, 0], self.mix[:, 1], self.mix[:, 2], self.mix[:, 3]
        u = thrust_norm[:, None] * col_t + torque_norm[:, 0:1] * col_r + torque_norm[:, 1:2] * col_p
        # Every desaturation gain is exactly zero when nothing saturates: skip the work then.
        if u.min() < 0.0 or u.max() > 1.0:
            u = _desaturate(u, col_t, reduce_only=True)
            u = _desaturate(u, col_r)
            u = _desaturate(u, col_p)
        u = u + torque_norm[:, 2:3] * col_y
        if u.min() < 0.0 or u.max() > 1.0:
            u = _desaturate(u, col_y, u_max=1.15)  # leave some yaw authority at full thrust
            u = _desaturate(u, col_t, reduce_only=True)
            u = np.clip(u, 0.0, 1.0)
        achieved = u @ self._unmix.T
        return u, achieved[:, :3]


class PositionController:
    """Cascaded P position / PID velocity loop (PX4 mc_pos_control structure) for Hold and Land."""

    def __init__(self, n: int, dt_s: float, gains: Px4Gains, hover_thrust_norm: float, gravity_mps2: float) -> None:
        self.g = gains
        self.dt_s = dt_s
        self.hover = hover_thrust_norm
        self.grav = gravity_mps2
        self.vel_int = np.zeros((n, 3))
        self._prev_vel = np.zeros((n, 3))

    def reset(self, mask: np.ndarray) -> None:
        self.vel_int[mask] = 0.0

    def update(self, pos: np.ndarray, vel: np.ndarray, pos_sp: np.ndarray, vel_ff: np.ndarray,
               z_vel_override: np.ndarray, yaw_sp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns (q_sp (N, 4), thrust_norm (N,)).

        ``z_vel_override`` (N,): NaN to control z position, else a vertical velocity setpoint.
        """
        g = self.g
        err = pos_sp - pos
        vel_sp = vel_ff.copy()
        vel_sp[:, :2] += g.xy_p * err[:, :2]
        vel_sp[:, 2] += g.z_p * err[:, 2]
        vz_fixed = np.isfinite(z_vel_override)
        vel_sp[:, 2] = np.where(vz_fixed, np.nan_to_num(z_vel_override), vel_sp[:, 2])
        sp_xy = np.linalg.norm(vel_sp[:, :2], axis=1, keepdims=True)
        vel_sp[:, :2] *= np.minimum(1.0, g.xy_vel_max_mps / np.maximum(sp_xy, 1e-9))
        vel_sp[:, 2] = np.clip(vel_sp[:, 2], -g.z_vel_max_up_mps, g.z_vel_max_dn_mps)
        verr = vel_sp - vel
        dvel = (vel - self._prev_vel) / self.dt_s
        self._prev_vel = vel.copy()
        kp = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        ki = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
        kd = np.array([g.xy_vel_d, g.xy_vel_d, 0.0])
        acc_sp = kp * verr + self.vel_int - kd * dvel
        self.vel_int = np.clip(self.vel_int + ki * verr * self.dt_s, -3.0, 3.0)
        # body z (FRD, pointing down) along gravity minus the commanded acceleration
        f = self.grav * _E3 - acc_sp
        f[:, 2] = np.maximum(f[:, 2], 0.1 * self.grav)  # never command thrust downward
        z_b = f / np.linalg.norm(f, axis=1, keepdims=True)
        cos_tilt = np.clip(z_b[:, 2], -1.0, 1.0)
        too_steep = cos_tilt < math.cos(g.tilt_max_rad)
        if np.any(too_steep):
            horiz = z_b[:, :2] / np.maximum(np.linalg.norm(z_b[:, :2], axis=1, keepdims=True), 1e-9)
            limited = np.concatenate([horiz * math.sin(g.tilt_max_rad),
                                      np.full((len(z_b), 1), math.cos(g.tilt_max_rad))], axis=1)
            z_b = np.where(too_steep[:, None], limited, z_b)
        # collective thrust so that the vertical component matches the request (PX4 style)
        thrust_vert = f[:, 2] * (self.hover / self.grav)
        thrust = np.clip(thrust_vert / np.maximum(z_b[:, 2], 1e-3), g.thr_min, g.thr_max)
        q_sp = quat.from_body_z_and_yaw(z_b, yaw_sp)
        return q_sp, thrust
