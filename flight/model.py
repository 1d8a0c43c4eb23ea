"""The NMPC's prediction model: the 13-state quadrotor with four motor-thrust inputs.

State x = [p_ned (3), v_ned (3), q_nb (4, [w,x,y,z]), w_frd (3)], input u = motor thrusts
T_k in newtons (PX4 quad-x order), parameters from the one :class:`~flight.airframe.Airframe`
the simulator also flies (docs/design.md §3, §4):

    p' = v
    v' = g e3 - (sum T / m) R(q) e3 - (k_dv / m) v + d
    q' = 1/2 q (x) [0, w]
    w' = J^-1 (tau - w x J w - k_dw w)

``d`` is the disturbance acceleration the controller estimates online (wind on a drag
model, hover-thrust error); the motor lag (50 ms) is not modelled, its effect is part of
the inner-loop tracking error bounded in the safety margin (docs/flight.md).
"""

from __future__ import annotations

import casadi as ca

from flight.airframe import PITCH_SIGNS, ROLL_SIGNS, YAW_SIGNS, Airframe

NX = 13
NU = 4
POS, VEL, QUAT, RATE = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)


def quat_rotate_e3(q):
    """R(q) e3: the body z axis in NED."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z)


def acceleration(af: Airframe, x, u, d):
    """Linear acceleration (NED) of state x under motor thrusts u and disturbance d."""
    e3 = ca.DM([0.0, 0.0, 1.0])
    thrust = u[0] + u[1] + u[2] + u[3]
    return af.gravity_mps2 * e3 - thrust / af.mass_kg * quat_rotate_e3(x[QUAT]) \
        - af.drag_linear_n_per_mps / af.mass_kg * x[VEL] + d


def dynamics(af: Airframe, x, u, d):
    q, w = x[QUAT], x[RATE]
    qdot = 0.5 * ca.vertcat(
        -q[1] * w[0] - q[2] * w[1] - q[3] * w[2],
        q[0] * w[0] + q[2] * w[2] - q[3] * w[1],
        q[0] * w[1] - q[1] * w[2] + q[3] * w[0],
        q[0] * w[2] + q[1] * w[1] - q[2] * w[0],
    )
    lever = af.arm_length_m
    kq = af.motor_torque_max_nm / af.motor_thrust_max_n
    tau = ca.vertcat(
        lever * sum(s * u[k] for k, s in enumerate(ROLL_SIGNS)),
        lever * sum(s * u[k] for k, s in enumerate(PITCH_SIGNS)),
        kq * sum(s * u[k] for k, s in enumerate(YAW_SIGNS)),
    )
    jx, jy, jz = af.inertia_kgm2
    jw = ca.vertcat(jx * w[0], jy * w[1], jz * w[2])
    wdot = (tau - ca.cross(w, jw) - af.drag_angular_nm_per_radps * w) / ca.DM([jx, jy, jz])
    return ca.vertcat(x[VEL], acceleration(af, x, u, d), qdot, wdot)


def rk4_step(af: Airframe, x, u, d, dt: float, substeps: int = 1):
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics(af, x, u, d)
        k2 = dynamics(af, x + 0.5 * h * k1, u, d)
        k3 = dynamics(af, x + 0.5 * h * k2, u, d)
        k4 = dynamics(af, x + h * k3, u, d)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
