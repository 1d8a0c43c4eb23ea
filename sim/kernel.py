"""The inner loops and physics of one control tick as one CasADi function (fast path).

numpy pays ~1 us per operation on small arrays, and one control tick of the reference
implementation (``sim.px4_control`` + ``sim.physics``) is a few hundred operations, so
the simulator's CPU would not scale down to the laptop-swarm budget. This module builds
the *same* equations symbolically: PX4 attitude P, rate PID with its anti-windup,
sequential-desaturation allocation, then ``substeps`` physics steps with ground contact,
for one vehicle, mapped over N vehicles and evaluated by CasADi's virtual machine in a
single call. ``tests/sim/test_kernel.py`` checks it against the numpy reference.

Packed column layout per vehicle (rows), in and out:
    state  0..17  pos(3) vel(3) q(4) rate(3) motor(4) on_ground(1)
    ctrl  18..32  integral(3) prev_rate(3) ang_acc(3) sat_pos(3) sat_neg(3)
    cmd   33..42  code(1) q_sp(4) rate_sp(3) use_rates(1) thrust(1)     (input only)
    wind  43..45                                                         (input only)
Outputs: state(18), ctrl(15), motors(4), saturated(1), then per substep pos(3) and
on_ground(1), then the largest touchdown speed.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from flight.airframe import Airframe
from sim.px4_control import Px4Gains, normalized_allocation

N_IN = 46
CODE_IDLE = 1
CODE_OFFBOARD = 2


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw]


def _conj(q):
    return [q[0], -q[1], -q[2], -q[3]]


def _canonical(q):
    return [ca.if_else(q[0] < 0, -c, c) for c in q]


def _normalize(q):
    n = ca.sqrt(sum(c * c for c in q))
    return [c / n for c in q]


def _body_z(q):
    w, x, y, z = q
    return [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _clip(x, lo, hi):
    return ca.fmin(ca.fmax(x, lo), hi)


def _from_two_vectors(src, dst):
    dt = sum(s * d for s, d in zip(src, dst))
    cr = _cross(src, dst)
    q = [1.0 + dt, *cr]
    # antiparallel: 180 degrees about an axis orthogonal to src
    alt = _cross(src, [1.0, 0.0, 0.0])
    small = ca.sqrt(sum(c * c for c in alt)) < 1e-6
    alt2 = _cross(src, [0.0, 1.0, 0.0])
    alt = [ca.if_else(small, a2, a1) for a1, a2 in zip(alt, alt2)]
    anti = dt < -1.0 + 1e-9
    q = [ca.if_else(anti, qa, qn) for qa, qn in zip([0.0, *alt], q)]
    return _normalize(q)


def _attitude(q, q_sp, g: Px4Gains):
    qd_red = _from_two_vectors(_body_z(q), _body_z(q_sp))
    degenerate = ca.logic_or(ca.fabs(qd_red[1]) > 1 - 1e-5, ca.fabs(qd_red[2]) > 1 - 1e-5)
    full = _qmul(qd_red, q)
    qd_red = [ca.if_else(degenerate, a, b) for a, b in zip(q_sp, full)]
    q_mix = _canonical(_qmul(_conj(qd_red), q_sp))
    yw = g.yaw_weight
    q_yaw = [ca.cos(yw * ca.acos(_clip(q_mix[0], -1.0, 1.0))), 0.0, 0.0,
             ca.sin(yw * ca.asin(_clip(q_mix[3], -1.0, 1.0)))]
    qd = _qmul(qd_red, q_yaw)
    qe = _canonical(_qmul(_conj(q), qd))
    return [_clip(2.0 * qe[1 + k] * g.att_p[k], -g.rate_max_radps[k], g.rate_max_radps[k]) for k in range(3)]


def _desat_gain(d, u, u_max):
    ks = []
    for di, ui in zip(d, u):
        if abs(di) <= 1e-7:
            continue
        ks.append(ca.if_else(ui < 0.0, (0.0 - ui) / di, ca.if_else(ui > u_max, (u_max - ui) / di, 0.0)))
    k_min = ks[0]
    k_max = ks[0]
    for k in ks[1:]:
        k_min = ca.fmin(k_min, k)
        k_max = ca.fmax(k_max, k)
    return ca.fmin(k_min, 0.0) + ca.fmax(k_max, 0.0)


def _desaturate(u, d, reduce_only=False, u_max=1.0):
    g = _desat_gain(d, u, u_max)
    if reduce_only:
        g = ca.fmin(g, 0.0)
    u = [ui + g * di for ui, di in zip(u, d)]
    g = 0.5 * _desat_gain(d, u, u_max)
    if reduce_only:
        g = ca.fmin(g, 0.0)
    return [ui + g * di for ui, di in zip(u, d)]


def _allocate(mix, unmix, torque, thrust):
    col = [list(map(float, mix[:, j])) for j in range(4)]
    u = [thrust * col[3][m] + torque[0] * col[0][m] + torque[1] * col[1][m] for m in range(4)]
    # PX4 only desaturates when something saturates; the gains are exactly zero otherwise,
    # so applying the sequence unconditionally is the same function.
    u = _desaturate(u, col[3], reduce_only=True)
    u = _desaturate(u, col[0])
    u = _desaturate(u, col[1])
    u = [u[m] + torque[2] * col[2][m] for m in range(4)]
    u = _desaturate(u, col[2], u_max=1.15)
    u = _desaturate(u, col[3], reduce_only=True)
    any_sat = None
    for m in range(4):
        s = ca.logic_or(u[m] < 0.0, u[m] > 1.0)
        any_sat = s if any_sat is None else ca.logic_or(any_sat, s)
    u = [ca.if_else(any_sat, _clip(um, 0.0, 1.0), um) for um in u]
    achieved = [sum(float(unmix[a, m]) * u[m] for m in range(4)) for a in range(3)]
    return u, achieved


def _physics(af: Airframe, dt, k_dv, k_dw, alpha, state, cmd, wind):
    p, v, q, w, mot, og = state[0:3], state[3:6], state[6:10], state[10:13], state[13:17], state[17]
    cmd = [_clip(c, 0.0, 1.0) for c in cmd]
    mot = [m + (c - m) * alpha for m, c in zip(mot, cmd)]
    mix = af.mixer_matrix()
    wrench = [sum(float(mix[r, k]) * mot[k] for k in range(4)) for r in range(4)]
    thrust_n, tau = wrench[0], wrench[1:]
    z_b = _body_z(q)
    acc = [z_b[k] * (-thrust_n / af.mass_kg) for k in range(3)]
    acc[2] = acc[2] + af.gravity_mps2
    if k_dv:
        acc = [acc[k] - (k_dv / af.mass_kg) * (v[k] - wind[k]) for k in range(3)]
    inertia = af.inertia_diag()
    jw = [w[k] * float(inertia[k]) for k in range(3)]
    gyro = _cross(w, jw)
    w_dot = [(tau[k] - gyro[k] - k_dw * w[k]) / float(inertia[k]) for k in range(3)]
    ground = og > 0.5
    # PX4 SIH's ground (sih.cpp, equations_of_motion): while the net force points down it cancels every force,
    # so a grounded vehicle stays put, tilted or not, and it turns freely under its torques
    hold = ca.logic_and(ground, acc[2] >= 0.0)
    acc = [ca.if_else(hold, 0.0, x) for x in acc]
    w_new = [w[k] + w_dot[k] * dt for k in range(3)]
    rv = [x * dt for x in w_new]
    angle = ca.sqrt(sum(x * x for x in rv))
    half = 0.5 * angle
    kq = ca.if_else(angle > 1e-12, ca.sin(half) / ca.if_else(angle > 1e-12, angle, 1.0), 0.5)
    dq = [ca.cos(half), kq * rv[0], kq * rv[1], kq * rv[2]]
    q_new = _normalize(_qmul(q, dq))
    v_new = [v[k] + acc[k] * dt for k in range(3)]
    p_new = [p[k] + v_new[k] * dt for k in range(3)]
    below = p_new[2] >= 0.0
    touch = ca.logic_and(below, ca.logic_not(ground))
    rest = ca.logic_or(below, hold)
    touch_speed = ca.if_else(touch, ca.sqrt(sum(x * x for x in v_new)), 0.0)
    # a touchdown stops the vehicle in one step, as SIH's does; its attitude and rates are its own (leveling it
    # here turned a hover tilted into a 3-4 m/s wind into pure lift: it left the ground and skimmed downwind
    # at 1.2 m/s)
    p_out = [p_new[0], p_new[1], ca.if_else(rest, 0.0, p_new[2])]
    v_out = [ca.if_else(rest, 0.0, x) for x in v_new]
    og_out = ca.if_else(rest, 1.0, 0.0)
    return [*p_out, *v_out, *q_new, *w_new, *mot, og_out], touch_speed


def build_tick(af: Airframe, gains: Px4Gains, *, physics_dt_s: float, substeps: int, drag: bool) -> ca.Function:
    x = ca.SX.sym("x", N_IN)
    xs = [x[k] for k in range(N_IN)]
    state, ctrl, cmd, wind = xs[0:18], xs[18:33], xs[33:43], xs[43:46]
    q, rate, og = state[6:10], state[10:13], state[17]
    integ, prev_rate, ang_acc, sat_pos, sat_neg = ctrl[0:3], ctrl[3:6], ctrl[6:9], ctrl[9:12], ctrl[12:15]
    code, q_sp, rate_sp_cmd, use_rates_cmd, thrust_cmd = cmd[0], cmd[1:5], cmd[5:8], cmd[8], cmd[9]
    g = gains
    dt_ctrl = physics_dt_s * substeps

    use_rates = ca.logic_and(use_rates_cmd > 0.5, code == CODE_OFFBOARD)
    att_rates = _attitude(q, q_sp, g)
    rate_sp = [ca.if_else(use_rates, r, a) for r, a in zip(rate_sp_cmd, att_rates)]
    powered = code >= CODE_IDLE
    landed = ca.logic_or(og > 0.5, ca.logic_not(powered))
    thrust = ca.if_else(code == CODE_IDLE, 0.0, thrust_cmd)

    rc = 1.0 / (2.0 * math.pi * g.dgyro_cutoff_hz)
    lpf = dt_ctrl / (rc + dt_ctrl)
    torque, new_integ, new_acc = [], [], []
    for k in range(3):
        raw = (rate[k] - prev_rate[k]) / dt_ctrl
        acc_f = ang_acc[k] + (raw - ang_acc[k]) * lpf
        err = rate_sp[k] - rate[k]
        t = g.rate_k[k] * (g.rate_p[k] * err + integ[k] - g.rate_d[k] * acc_f) + g.rate_ff[k] * rate_sp[k]
        e = ca.if_else(sat_pos[k] > 0.5, ca.fmin(err, 0.0), err)
        e = ca.if_else(sat_neg[k] > 0.5, ca.fmax(e, 0.0), e)
        i_factor = ca.fmax(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
        ni = _clip(integ[k] + i_factor * g.rate_k[k] * g.rate_i[k] * e * dt_ctrl, -g.rate_int_lim[k],
                   g.rate_int_lim[k])
        new_integ.append(ca.if_else(landed, integ[k], ni))
        new_acc.append(acc_f)
        torque.append(_clip(t, -1.0, 1.0))

    mix = normalized_allocation(af)
    motors, achieved = _allocate(mix, np.linalg.pinv(mix), torque, thrust)
    new_sat_pos = [ca.if_else(a < t - 1e-6, 1.0, 0.0) for a, t in zip(achieved, torque)]
    new_sat_neg = [ca.if_else(a > t + 1e-6, 1.0, 0.0) for a, t in zip(achieved, torque)]
    motors = [ca.if_else(powered, m, 0.0) for m in motors]
    sat = None
    for m in motors:
        s = ca.logic_or(m <= 0.0, m >= 1.0)
        sat = s if sat is None else ca.logic_or(sat, s)
    saturated = ca.if_else(ca.logic_and(powered, sat), 1.0, 0.0)

    k_dv = af.drag_linear_n_per_mps if drag else 0.0
    k_dw = af.drag_angular_nm_per_radps if drag else 0.0
    alpha = 1.0 - math.exp(-physics_dt_s / af.motor_time_constant_s)
    s = state
    trace = []
    max_touch = 0.0
    for _ in range(substeps):
        s, ts = _physics(af, physics_dt_s, k_dv, k_dw, alpha, s, motors, wind)
        trace += [s[0], s[1], s[2], s[17]]
        max_touch = ca.fmax(max_touch, ts)
    new_ctrl = [*new_integ, *rate, *new_acc, *new_sat_pos, *new_sat_neg]
    out = ca.vertcat(*s, *new_ctrl, *motors, saturated, *trace, max_touch)
    return ca.Function("px4_tick", [x], [out])


class TickKernel:
    """``build_tick`` mapped over N vehicles; call with the packed (46, N) input matrix.

    ``compile=True`` builds it to C once (cached, see ``flight.compiled``), else CasADi's
    virtual machine evaluates it (about 5x slower, same numbers).
    """

    def __init__(self, af: Airframe, gains: Px4Gains, n: int, *, physics_dt_s: float, substeps: int,
                 drag: bool, compile: bool = True) -> None:
        self.n = n
        self.substeps = substeps
        f = build_tick(af, gains, physics_dt_s=physics_dt_s, substeps=substeps, drag=drag)
        f = f.map(f"px4_tick_{n}", "serial", n, [], []) if n > 1 else f
        self.how = "interpreted"
        if compile:
            from flight.compiled import compiled

            f, self.how = compiled(f)
        self._f = f
        # Evaluate through a FunctionBuffer bound to these two arrays: ~1 us of call overhead
        # instead of ~30 us for DM conversions. The arrays must never be rebound.
        self.inp = np.zeros((N_IN, n), order="F")
        self.out = np.zeros((f.size1_out(0), n), order="F")
        self._buf, self._eval = f.buffer()
        self._buf.set_arg(0, memoryview(self.inp.ravel(order="F")))
        self._buf.set_res(0, memoryview(self.out.ravel(order="F")))

    def __call__(self) -> np.ndarray:
        self._eval()
        return self.out
