"""ECBF-NMPC solved by SQP-RTI: one QP per control step.

Sans-I/O: :meth:`EcbfNmpc.step` takes the measured state, the reference, the neighbours,
the disturbance estimate and the geofence, and returns the new solution; it never reads a
clock (the caller passes the time since the previous step for the warm-start shift).

The QP is in delta form around the linearization point w_bar (the previous solution,
shifted by the elapsed time). Variables per stage k < N: [dx_k (13), du_k (4), ds_k (1)],
then dx_N: ``ds_k`` is one exact-penalty slack shared by the ECBF rows of stage k, zero
whenever a safe solution exists. Constraint rows in hpipm's order: the 13 dynamics rows
of stage k, then stage k's general rows (ECBF rows against every slot of the safety set
and the tilt row; none at stage 0, where thrust inputs cannot satisfy an ECBF row).
The QP-data function (defects, row values, the constraint Jacobian) is code-generated and
compiled once (flight.compiled). The QP is solved in one compiled C call with the QP-data
function (flight.hpipm_direct), by swarmd's own fixed-size Riccati IPM (default,
flight/riccati_qp.c) or by hpipm's own C API (``qp_interface = "direct"``), residuals checked
at exit either way; or through CasADi's ``conic('hpipm')`` called from Python
(``qp_interface = "casadi"``, and the fallback). hpipm embedded in a CasADi Function or in
CasADi-generated C crashed (the issue's notes), so neither does that.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from flight import DEFAULT_QP_INTERFACE, QP_INTERFACES, model
from flight import quaternion as quat
from flight.airframe import SIH_QUADX, Airframe
from flight.compiled import compiled
from flight.hpipm_direct import STATUS, DirectQp
from flight.model import NU, NX, POS, QUAT, RATE, VEL

log = logging.getLogger("swarmd.nmpc")

# per neighbour slot: pos (3), vel (3), age at t0, share, active, d_eff, slack scale, vertical weight (1: the
# barrier's distance is 3-D; 0: horizontal only, the neighbour a vertical cylinder)
NB_FIELDS = 12
# a landing's speed bounds (down, and north/east in the crawl) hold from stage 1, starting no lower than the
# measured speed and tightening at this deceleration. From stage 2 only, the plan dived in stage 1 to catch
# its reference and braked at stage 2: a vertical limit cycle at 20 Hz (crawls sinking at 1.2 m/s); a bound
# below the present speed at once would ask for a manoeuvre the vehicle cannot fly
LANDING_RAMP_MPS2 = 2.0
BIG = 1e4  # hpipm needs finite bounds (CasADi's default inf of 1e8 makes every QP fail)


def _ramped_cap(limit: float, present: float, t_s: np.ndarray) -> np.ndarray:
    """A speed bound per stage: ``limit``, or where the vehicle is faster now, its present speed tightening at
    LANDING_RAMP_MPS2 over ``t_s`` (from 0)."""
    return np.maximum(max(0.0, limit), present - LANDING_RAMP_MPS2 * np.maximum(t_s, 0.0))


@dataclass(frozen=True)
class NmpcConfig:
    horizon_s: float = 1.5
    nodes: int = 15
    rk4_substeps: int = 1
    tilt_max_deg: float = 45.0
    rate_max_radps: tuple[float, float, float] = (3.0, 3.0, 1.5)  # < PX4 MC_*RATE_MAX (220, 220, 200 deg/s)
    speed_box_mps: float = 3.0  # |v| per axis from stage 2 on (1.5 v_max)
    terminal_speed_mps: float = 0.5  # terminal braking constraint: stop within the horizon
    max_neighbours: int = 6
    q_pos: tuple[float, float, float] = (200.0, 200.0, 200.0)
    q_vel: tuple[float, float, float] = (15.0, 15.0, 15.0)
    q_att: tuple[float, float, float, float] = (0.0, 10.0, 10.0, 10.0)
    q_rate: tuple[float, float, float] = (0.2, 0.2, 0.2)
    r_thrust: float = 1.0
    terminal_factor: float = 5.0
    ecbf_first_stage: int = 2  # ECBF rows from this stage on (stage 0 is infeasible with thrust inputs)
    prox_thrust: float = 0.0  # RTI step damping on the motor thrusts (N^-2)
    # The applied input (the first ``motor_headroom_stages`` stages) keeps its motor thrusts in
    # [h, 1 - h] T_max, so PX4's rate loop has the rest for its torques; later stages keep the full
    # range, so the horizon's braking stays as feasible as before. Without it the dense swaps
    # saturated motors 2-5 % of the flight; headroom on every stage made hpipm hit its iteration
    # limit and walked vehicles down the ladder (virtual-time sweep in docs/flight.md#saturation).
    motor_headroom: float = 0.2
    motor_headroom_stages: int = 1
    # the exact-penalty slack's weights; the L1 weight must outbid any pull of the reference (a goal or a
    # crowd inside a barrier: at 5e3 the lockstep kill scenario saw references win, to 0.20 m), and the IPM's
    # initial barrier follows it to the cost's scale (at 5e4 with mu0 = 100, 22 % of solves failed)
    slack_l1: float = 5e4
    slack_l2: float = 50.0
    hpipm_mode: str = "speed_abs"  # hpipm's paths only; riccati has one exit test (flight/riccati_qp.c)
    hpipm_iter_max: int = 30  # the IPM iteration limit, riccati's too
    hpipm_mu0: float = 1000.0  # the initial barrier at the cost's scale (the slack's L1 weight): both IPMs
    # "riccati": the QP-data function and swarmd's own Riccati IPM in one compiled C call
    # (flight/riccati_qp.c); "direct": the same with hpipm, its structures kept between steps
    # (flight/hpipm_qp.c); "casadi": CasADi's conic('hpipm'), which rebuilds them every call. Same QP;
    # riccati falls back to direct if it will not build, and both to casadi without a compiler.
    qp_interface: str = DEFAULT_QP_INTERFACE
    # riccati and direct paths: a QP solution whose equality or inequality residual exceeds this is a failed
    # solve (the ladder takes over); measured at exit 1e-11 and below (docs/flight.md#solver)
    qp_residual_max: float = 1e-6

    def __post_init__(self) -> None:
        if not 0.2 <= self.horizon_s <= 5.0:
            raise ValueError("nmpc.horizon_s must be in [0.2, 5]")
        if not 3 <= self.nodes <= 60:
            raise ValueError("nmpc.nodes must be in [3, 60]")
        if not 1 <= self.max_neighbours <= 12:
            raise ValueError("nmpc.max_neighbours must be in [1, 12]")
        if not 5.0 <= self.tilt_max_deg <= 60.0:
            raise ValueError("nmpc.tilt_max_deg must be in [5, 60]")
        if not 0.0 <= self.motor_headroom <= 0.3:
            raise ValueError("nmpc.motor_headroom must be in [0, 0.3]")
        if not 1 <= self.motor_headroom_stages <= self.nodes:
            raise ValueError("nmpc.motor_headroom_stages must be in [1, nodes]")
        if not 1 <= self.ecbf_first_stage < self.nodes:
            raise ValueError("nmpc.ecbf_first_stage must be in [1, nodes)")
        if self.hpipm_mode not in ("speed_abs", "speed", "balance", "robust"):
            raise ValueError("nmpc.hpipm_mode must be speed_abs, speed, balance or robust")
        if self.qp_interface not in QP_INTERFACES:
            raise ValueError(f"nmpc.qp_interface must be one of {', '.join(QP_INTERFACES)}")
        if not 0.0 <= self.qp_residual_max <= 1e-2:
            raise ValueError("nmpc.qp_residual_max must be in [0, 1e-2]")

    @property
    def dt_s(self) -> float:
        return self.horizon_s / self.nodes

    def slot_variants(self) -> list[int]:
        """Problems built: rows for 0, 2 and max_neighbours neighbours; a solve uses the smallest that fits."""
        return sorted({0, min(2, self.max_neighbours), self.max_neighbours})


@dataclass
class NmpcResult:
    ok: bool
    status: str
    x_traj: np.ndarray  # (N+1, 13)
    u_traj: np.ndarray  # (N, 4) motor thrusts, N
    slack_max: float
    solve_s: float
    qp_iterations: int = -1
    ecbf_rows_active: int = 0
    qp_s: float = math.nan  # of solve_s: the QP data and the QP solve (the direct path: its one C call)
    qp_res_eq: float = math.nan  # the QP's largest equality / inequality residual at exit (direct path only)
    qp_res_ineq: float = math.nan

    def state_at(self, t_s: float, dt_s: float) -> np.ndarray:
        """Linear interpolation of the predicted state at ``t_s`` after stage 0."""
        k = min(int(t_s / dt_s), len(self.x_traj) - 2)
        a = min(1.0, max(0.0, t_s / dt_s - k))
        return (1 - a) * self.x_traj[k] + a * self.x_traj[k + 1]


@dataclass
class _Layout:
    n: int
    stage: int = NX + NU + 1

    @property
    def n_w(self) -> int:
        return self.n * self.stage + NX

    def x(self, k: int) -> slice:
        return slice(k * self.stage, k * self.stage + NX)

    def u(self, k: int) -> slice:
        return slice(k * self.stage + NX, k * self.stage + NX + NU)

    def s(self, k: int) -> int:
        return k * self.stage + NX + NU


@dataclass
class _Problem:
    """One built QP: the compiled QP-data function and its hpipm solver, for ``slots`` neighbours."""

    slots: int
    fn: ca.Function
    how: str
    qp: ca.Function | None  # CasADi's conic, when the direct driver is not used
    rows_eq: np.ndarray  # bool masks over the constraint rows
    rows_ecbf: np.ndarray
    rows_tilt: np.ndarray
    direct: DirectQp | None = None


def _build(af: Airframe, cfg: NmpcConfig, lay: _Layout, slots: int) -> tuple[ca.Function, list[str], ca.Sparsity]:
    """The QP-data function (row values and their Jacobian over w) for ``slots`` neighbour slots, its row
    kinds and its Jacobian's sparsity.

    Built stage by stage: one SX function per kind of stage (its rows and their exact Jacobian over
    [x_k, u_k, s_k, x_{k+1}]) called from an MX function that places the blocks. The rows, their
    sparsity and their values are the same as one SX function over all of w, but the generated code
    holds each kind of stage once instead of N times (with six slots the library, riccati driver
    included, is 0.34 MB instead of 0.68 MB): paced at 100 Hz the code is out of the caches at every
    step, and fetching it cost 0.23 ms a step against 0.10 ms (docs/flight.md#solver); gcc also
    builds it 4-5x faster.
    """
    n, dt, sw = lay.n, cfg.dt_s, lay.stage
    z = ca.SX.sym("z", sw + NX)  # stage k's x_k, u_k, s_k and x_{k+1}: contiguous in w
    nbp = ca.SX.sym("nb", slots * NB_FIELDS)
    d = ca.SX.sym("d", 3)
    gains = ca.SX.sym("gains", 6)  # k0, k1, p1, own velocity at t0 (3)
    t_k = ca.SX.sym("t_k")  # the stage's time from t0
    x, u, s, x_next = z[:NX], z[NX:NX + NU], z[NX + NU], z[sw:]

    def stage(kind: str) -> tuple[ca.Function, list[str]]:
        """kind: "first" (stage 0: dynamics only), "off" (ECBF rows present but inactive), "on"."""
        rows, kinds = [model.rk4_step(af, x, u, d, dt, cfg.rk4_substeps) - x_next], ["eq"] * NX
        if kind != "first":
            a_i = model.acceleration(af, x, u, d)
            for j in range(slots):
                o = j * NB_FIELDS
                pj, vj = nbp[o:o + 3], nbp[o + 3:o + 6]
                age, share, active, deff, c_s = nbp[o + 6], nbp[o + 7], nbp[o + 8], nbp[o + 9], nbp[o + 10]
                mask = ca.vertcat(1.0, 1.0, nbp[o + 11])
                p_rel = mask * (x[POS] - (pj + vj * (age + t_k)))
                v_rel = mask * (x[VEL] - vj)
                h = ca.dot(p_rel, p_rel) - deff * deff
                hd = 2 * ca.dot(p_rel, v_rel)
                row = 2 * ca.dot(p_rel, a_i) + share * (2 * ca.dot(v_rel, v_rel) + gains[1] * hd + gains[0] * h)
                on = active if kind == "on" else 0.0
                # the stage's one slack relaxes every row it is in; c_s > 1 lets it relax this row more per unit,
                # so an envelope that cannot be kept (a lost neighbour's) costs the live neighbours' rows little
                rows.append(on * row + (1 - on) * 1e3 + c_s * s)
                kinds.append(f"ecbf{j}")
                # the ECBF's first nested set, psi1 = h' + p1 h >= 0, as a state constraint: it has no
                # instantaneous thrust lever, so a plan cannot meet it with an acceleration it never flies
                v0 = gains[3:6]
                psi1 = 2 * ca.dot(p_rel, x[VEL] - v0) + share * (2 * ca.dot(p_rel, v0 - vj) + gains[2] * h)
                rows.append(active * psi1 + (1 - active) * 1e3 + c_s * s)
                kinds.append(f"psi{j}")
            q = x[QUAT]
            rows.append(q[1] * q[1] + q[2] * q[2])
            kinds.append("tilt")
        g = ca.vertcat(*rows)
        return ca.Function(f"stage_{kind}", [z, nbp, d, gains, t_k], [g, ca.jacobian(g, z)]), kinds

    stages = {kind: stage(kind) for kind in ("first", "off", "on")}
    q = x[QUAT]
    g_tilt = q[1] * q[1] + q[2] * q[2]
    terminal = ca.Function("stage_terminal", [x], [g_tilt, ca.jacobian(g_tilt, x)])
    w, nb_m, d_m, gains_m = (ca.MX.sym(name, size) for name, size in
                             (("w", lay.n_w), ("nb", slots * NB_FIELDS), ("d", 3), ("gains", 6)))
    gs, jacs, kinds = [], [], []
    for k in range(n):
        kind = "first" if k == 0 else "on" if k >= cfg.ecbf_first_stage else "off"
        fn_k, kinds_k = stages[kind]
        g_k, jac_k = fn_k(w[k * sw:k * sw + sw + NX], nb_m, d_m, gains_m, k * dt)
        gs.append(g_k)
        kinds += kinds_k
        jacs.append(ca.horzcat(ca.MX(len(kinds_k), k * sw), jac_k, ca.MX(len(kinds_k), lay.n_w - k * sw - sw - NX)))
    g_n, jac_n = terminal(w[n * sw:])
    gs.append(g_n)
    kinds.append("tilt")
    jacs.append(ca.horzcat(ca.MX(1, n * sw), jac_n))
    g, jac = ca.vertcat(*gs), ca.vertcat(*jacs)
    fn = ca.Function(f"swarmd_nmpc_qp_n{n}_s{slots}", [w, nb_m, d_m, gains_m], [g, jac], ["w", "nb", "d", "gains"],
                     ["g", "jac"])
    return fn, kinds, jac.sparsity()


def prebuild(cfg: NmpcConfig = NmpcConfig(), cache_dir=None) -> str:
    """Build (or find cached) every compiled artifact of ``cfg``; returns how. Launchers call it before
    starting N daemons, which would otherwise all wait on the builder's lock during their start-up."""
    return EcbfNmpc(cfg=cfg, cache_dir=cache_dir).how


class EcbfNmpc:
    def __init__(self, airframe: Airframe = SIH_QUADX, cfg: NmpcConfig = NmpcConfig(), *, compile: bool = True,
                 cache_dir=None) -> None:
        self.af = airframe
        self.cfg = cfg
        # the ECBF's braking assumes level flight at the tilt bound is possible within the thrust planned
        need_n = airframe.mass_kg * airframe.gravity_mps2 / math.cos(math.radians(cfg.tilt_max_deg))
        have_n = 4.0 * (1.0 - cfg.motor_headroom) * airframe.motor_thrust_max_n
        if have_n < need_n:
            raise ValueError(f"nmpc.motor_headroom {cfg.motor_headroom:g} leaves {have_n:.1f} N of thrust, less "
                             f"than the {need_n:.1f} N level flight at the {cfg.tilt_max_deg:g} deg tilt bound needs")
        n = cfg.nodes
        self.lay = _Layout(n)
        self._H = self._hessian()
        self._tilt_ub = (1.0 - math.cos(math.radians(cfg.tilt_max_deg))) / 2.0
        self._problems = [self._problem(k, compile, cache_dir) for k in cfg.slot_variants()]
        self.how = self._problems[-1].how
        self._hdiag = np.asarray(ca.diag(self._H)).ravel() - self._prox
        self._static_bounds()
        self.w_bar: np.ndarray | None = None
        self.hover_u_n = airframe.hover_motor_thrust_n

    def clone(self) -> EcbfNmpc:
        """Another solver over the same built problem (shared compiled functions), with its own warm start."""
        other = object.__new__(EcbfNmpc)
        other.__dict__.update(self.__dict__)
        other.w_bar = None
        return other

    # --- set-up -------------------------------------------------------------------------
    def _problem(self, slots: int, compile: bool, cache_dir) -> _Problem:
        cfg, n = self.cfg, self.lay.n
        fn, kinds, jac_sp = _build(self.af, cfg, self.lay, slots)
        kinds = np.array(kinds)
        ng = [0] + [2 * slots + 1] * (n - 1) + [1]
        ecbf = np.char.startswith(kinds, "ecbf") | np.char.startswith(kinds, "psi")
        if compile and cfg.qp_interface in ("direct", "riccati"):
            gen = kinds[kinds != "eq"]
            lo_off = np.where(gen == "tilt", -BIG, 0.0)  # ECBF rows: row >= 0; tilt row: row <= tilt_ub
            hi_off = np.where(gen == "tilt", self._tilt_ub, BIG)
            for solver in (("riccati", "hpipm") if cfg.qp_interface == "riccati" else ("hpipm",)):
                direct = DirectQp.build(fn, jac_sp, kinds == "eq", ng, NX, NU + 1,
                                        np.asarray(ca.diag(self._H)).ravel(), lo_off, hi_off, BIG, cfg.hpipm_mode,
                                        cfg.hpipm_iter_max, cfg.hpipm_mu0, directory=cache_dir, solver=solver)
                if direct is not None:
                    path = "riccati" if solver == "riccati" else "direct"
                    return _Problem(slots, fn, f"{path}-{direct.how}", None, kinds == "eq", ecbf,
                                    kinds == "tilt", direct)
                if solver == "riccati":
                    log.warning("the riccati QP driver did not build: trying hpipm's (direct)")
        how = "interpreted"
        if compile:
            fn, how = compiled(fn, directory=cache_dir)
        opts = {"N": n, "nx": [NX] * (n + 1), "nu": [NU + 1] * n + [0], "ng": ng, "inf": BIG,
                "error_on_fail": False, "print_problem": False,
                "hpipm": {"mode": cfg.hpipm_mode, "iter_max": cfg.hpipm_iter_max, "mu0": cfg.hpipm_mu0}}
        qp = ca.conic(f"swarmd_nmpc_s{slots}", "hpipm", {"h": self._H.sparsity(), "a": jac_sp}, opts)
        return _Problem(slots, fn, how, qp, kinds == "eq", ecbf, kinds == "tilt")

    def _hessian(self) -> ca.DM:
        c, lay = self.cfg, self.lay
        q = np.concatenate([c.q_pos, c.q_vel, c.q_att, c.q_rate])
        diag = np.zeros(lay.n_w)
        for k in range(lay.n):
            diag[lay.x(k)] = q
            diag[lay.u(k)] = c.r_thrust
            diag[lay.s(k)] = c.slack_l2
        diag[lay.x(lay.n)] = q * c.terminal_factor
        diag[lay.x(0)] = np.maximum(diag[lay.x(0)], 1e-6)
        self._prox = np.zeros(lay.n_w)
        for k in range(lay.n):
            self._prox[lay.u(k)] = c.prox_thrust
        # the proximal term penalizes the step, not the deviation from the reference: it enters H only
        return ca.DM(ca.diag(ca.DM(np.maximum(diag + self._prox, 1e-8))))

    def _static_bounds(self) -> None:
        cfg, lay, n = self.cfg, self.lay, self.lay.n
        lo, hi = np.full(lay.n_w, -BIG), np.full(lay.n_w, BIG)
        rate_max = np.asarray(cfg.rate_max_radps)
        pos_idx, vz_idx, vxy_idx, qxy_idx = [], [], [], []
        for k in range(1, n + 1):
            xs = np.arange(lay.n_w)[lay.x(k)]
            pos_idx.append(xs[POS])
            qxy_idx += list(xs[QUAT][1:3])
            vz_idx.append(xs[VEL][2])
            vxy_idx.append(xs[VEL][:2])
            lo[xs[RATE]], hi[xs[RATE]] = -rate_max, rate_max
            # |q_x|, |q_y| <= sin(tilt/2) as boxes: the quadratic tilt row has a zero gradient at level
            # attitude, so from hover the first QP would not see it; the boxes bind from the start
            qb = math.sin(math.radians(cfg.tilt_max_deg) / 2.0)
            lo[xs[QUAT]], hi[xs[QUAT]] = (-1.5, -qb, -qb, -1.5), (1.5, qb, qb, 1.5)
            v = cfg.terminal_speed_mps if k == n else (cfg.speed_box_mps if k >= 2 else BIG)
            lo[xs[VEL]], hi[xs[VEL]] = -v, v
        for k in range(n):
            h = cfg.motor_headroom if k < cfg.motor_headroom_stages else 0.0
            lo[lay.u(k)] = h * self.af.motor_thrust_max_n
            hi[lay.u(k)] = (1.0 - h) * self.af.motor_thrust_max_n
            lo[lay.s(k)], hi[lay.s(k)] = 0.0, (BIG if k >= 1 else 0.0)
        self._lo, self._hi = lo, hi
        self._pos_idx = np.concatenate(pos_idx).reshape(n, 3)
        self._vz_idx = np.array(vz_idx, dtype=int)  # the down speed of stages 1..N
        self._vxy_idx = np.array(vxy_idx, dtype=int).reshape(-1, 2)  # their north and east speeds
        self._v_t_s = np.arange(1, n + 1) * cfg.dt_s  # those stages' times
        self._qxy_idx = np.array(qxy_idx, dtype=int)  # q_x, q_y of stages 1..N (the tilt boxes)
        self._g_slack = np.zeros(lay.n_w)
        self._g_slack[[lay.s(k) for k in range(n)]] = cfg.slack_l1

    def reset(self, x_meas: np.ndarray) -> None:
        lay = self.lay
        w = np.zeros(lay.n_w)
        for k in range(lay.n + 1):
            w[lay.x(k)] = x_meas
            w[lay.x(k)][VEL] = 0.0
            w[lay.x(k)][RATE] = 0.0
        w[lay.x(0)] = x_meas
        for k in range(lay.n):
            w[lay.u(k)] = self.hover_u_n
        self.w_bar = w

    def _shift(self, elapsed_s: float) -> None:
        """Move the linearization point ``elapsed_s`` along the previous solution."""
        lay, dt = self.lay, self.cfg.dt_s
        a = min(1.0, max(0.0, elapsed_s / dt))
        if a == 0.0:
            return
        w = self.w_bar
        # x_k <- (1-a) x_k + a x_{k+1} for k < N and u_k <- (1-a) u_k + a u_{k+1} for k < N-1 (slack with it):
        # in the stage-major layout both are "this entry and the one a stage later"; u_{N-1} and x_N stay
        m = (lay.n - 1) * lay.stage + NX
        out = w.copy()
        out[:m] = (1 - a) * w[:m] + a * w[lay.stage:m + lay.stage]
        self.w_bar = out

    # --- one RTI step -----------------------------------------------------------------------
    def step(self, x_meas: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, neighbours: np.ndarray,
             d_ned_mps2: np.ndarray, fence_lo_ned_m: np.ndarray, fence_hi_ned_m: np.ndarray,
             gains: tuple[float, float, float], elapsed_s: float, v_down_max_mps: float = math.inf,
             tilt_max_deg: float = math.inf, v_planar_max_mps: float = math.inf,
             v_up_max_mps: float = math.inf, v_down_env_mps: np.ndarray | None = None) -> NmpcResult:
        """x_ref (N+1, 13), u_ref (N, 4), neighbours (max_neighbours, NB_FIELDS) from :meth:`neighbour_rows`.
        ``v_down_max_mps``: a hard bound on the plan's down speed from stage 1 on (a landing's: a barrier
        pushing a landing vehicle down must not drive it into the ground); where the vehicle sinks faster now,
        the bound starts at that speed and tightens at ``LANDING_RAMP_MPS2``. ``tilt_max_deg``: a tighter tilt
        box than the configured one for this step (near the ground a 30 deg tilt sheds lift the vehicle lacks).
        ``v_planar_max_mps``: a bound on the plan's north and east speeds from stage 1 on (a crawl's: near the
        ground a barrier must not slide the vehicle sideways fast); where the vehicle moves faster now, the
        bound starts at that speed and tightens at ``LANDING_RAMP_MPS2``. ``v_up_max_mps``: the same for the
        plan's up speed, tightening from stage 2 (a crawl's: with the tilt bounded, a barrier the plan cannot
        meet sideways bought sideways acceleration with thrust, and the crawl bobbed +-0.7 m/s a few decimetres
        above the ground). ``v_down_env_mps`` (N,): a bound on the down speed of each of stages 1..N (the
        controller's sink limiter's envelope: a plan that sank faster would be flown with the thrust the limiter
        adds, not the thrust planned)."""
        t0 = time.perf_counter()
        cfg, lay = self.cfg, self.lay
        n = lay.n
        if self.w_bar is None or elapsed_s > 2 * cfg.dt_s:
            self.reset(x_meas)
        else:
            self._shift(elapsed_s)
        w = self.w_bar
        x_meas = np.asarray(x_meas, dtype=float)
        # keep the quaternion in the hemisphere of the previous solution (q and -q are one attitude)
        if np.dot(x_meas[QUAT], w[lay.x(0)][QUAT]) < 0:
            x_meas = x_meas.copy()
            x_meas[QUAT] *= -1
        par = np.concatenate([np.asarray(gains, dtype=float), x_meas[VEL]])
        active = int(np.count_nonzero(neighbours[:, 8] > 0.5))
        prob = next(p for p in self._problems if p.slots >= active)
        nb = neighbours[:prob.slots].ravel()
        # variable bounds (static parts precomputed; the fence and x0 change per step)
        p0 = x_meas[POS]
        lo, hi = self._lo.copy(), self._hi.copy()
        lo[self._pos_idx] = np.minimum(fence_lo_ned_m, p0 - 0.05)
        hi[self._pos_idx] = np.maximum(fence_hi_ned_m, p0 + 0.05)
        if v_down_max_mps < BIG:
            cap = _ramped_cap(v_down_max_mps, float(x_meas[VEL][2]), self._v_t_s)
            hi[self._vz_idx] = np.minimum(hi[self._vz_idx], cap)
        if v_down_env_mps is not None:
            hi[self._vz_idx] = np.minimum(hi[self._vz_idx], v_down_env_mps)
        if v_up_max_mps < BIG:
            # a climb is slowed by cutting thrust, but the applied stage keeps its motor headroom (0.2 of full
            # thrust, ~0.4 x hover): over it the cap tightens at half of what gravity and the disturbance leave
            # above that floor, then at the full ramp. On the ground the observer reads the ground's push as an
            # upward disturbance (to its 5 m/s^2 limit), which leaves under 1 m/s^2, while PX4's wandering speed
            # estimate says the vehicle climbs: the full ramp from stage 1 made every QP infeasible there
            # (MIN_STEP), and the failure ladder braked at hover thrust on the ground. Not tightening over the
            # applied stage at all let the real vehicle's excess ratchet a climb up to 0.6 m/s
            floor_mps2 = 4 * cfg.motor_headroom * self.af.motor_thrust_max_n / self.af.mass_kg
            brake1 = min(LANDING_RAMP_MPS2, max(0.0, 0.5 * (self.af.gravity_mps2 + float(d_ned_mps2[2]) - floor_mps2)))
            cap = _ramped_cap(v_up_max_mps, -float(x_meas[VEL][2]) - brake1 * cfg.dt_s, self._v_t_s - cfg.dt_s)
            lo[self._vz_idx] = np.maximum(lo[self._vz_idx], -cap)
        if v_planar_max_mps < BIG:
            # from the present speed at stage 1, plus what the present tilt still adds over the applied stage:
            # sideways, the vehicle must tilt back before it can slow down. Without that growth a vehicle tilted
            # while its estimated speed sat at the cap (PX4's wanders by 0.1-0.3 m/s on the ground) had no
            # feasible plan: MIN_STEP on most failing crawl ticks on the simulator's px4-sih profile
            cos_tilt = max(float(quat.body_z_ned(x_meas[QUAT])[2]), 0.1)  # R33
            grow = self.af.gravity_mps2 * math.sqrt(1.0 - cos_tilt * cos_tilt) / cos_tilt * cfg.dt_s
            cap = _ramped_cap(v_planar_max_mps, float(np.max(np.abs(x_meas[VEL][:2]))) + grow,
                              self._v_t_s - cfg.dt_s)
            hi[self._vxy_idx] = np.minimum(hi[self._vxy_idx], cap[:, None])
            lo[self._vxy_idx] = np.maximum(lo[self._vxy_idx], -cap[:, None])
        if tilt_max_deg < cfg.tilt_max_deg:
            qb = math.sin(math.radians(max(1.0, tilt_max_deg)) / 2.0)
            lo[self._qxy_idx], hi[self._qxy_idx] = -qb, qb
        x0s = lay.x(0)
        lo[x0s] = x_meas
        hi[x0s] = x_meas
        lbx = np.clip(lo - w, -BIG, BIG)
        ubx = np.clip(hi - w, -BIG, BIG)
        # a state bound the linearization point already violates is relaxed to it
        bad = lbx > ubx
        lbx[bad] = ubx[bad] = 0.0
        # gradient of the tracking cost at w_bar
        ref = np.empty(lay.n_w)
        ref[:n * lay.stage] = np.hstack([x_ref[:n], u_ref, np.zeros((n, 1))]).ravel()
        ref[lay.x(n)] = x_ref[n]
        grad = self._hdiag * (w - ref) + self._g_slack
        t_qp = time.perf_counter()
        if prob.direct is not None:
            code, dw, info = prob.direct.solve(w, nb, d_ned_mps2, par, lbx, ubx, grad)
            ok = code == 0 and bool(np.all(np.isfinite(dw)))
            status, iters = STATUS.get(code, f"status {code}"), int(info[0])
            res_eq, res_ineq = float(info[2]), float(info[3])
            if ok and not (res_eq <= cfg.qp_residual_max and res_ineq <= cfg.qp_residual_max):
                ok, status = False, "RESIDUAL"  # a plan that does not meet its own rows is not flown
        else:
            ok, status, iters, dw = self._solve_conic(prob, w, nb, d_ned_mps2, par, lbx, ubx, grad)
            res_eq = res_ineq = math.nan
        qp_s = time.perf_counter() - t_qp
        if ok:
            w = w + dw
            w[x0s] = x_meas
            self.w_bar = w
        body = w[:n * lay.stage].reshape(n, lay.stage)
        x_traj = np.vstack([body[:, :NX], w[lay.x(n)]])
        u_traj = body[:, NX:NX + NU].copy()
        slack = float(np.max(body[:, NX + NU])) if ok else math.nan
        return NmpcResult(ok, status, x_traj, u_traj, slack, time.perf_counter() - t0, iters, active, qp_s,
                          res_eq, res_ineq)

    def _solve_conic(self, prob: _Problem, w, nb, d, par, lbx, ubx, grad) -> tuple[bool, str, int, np.ndarray]:
        g_val, jac = prob.fn(w, nb, d, par)
        g_val = g_val.full().ravel()
        lba = np.full(g_val.shape, -BIG)
        uba = np.full(g_val.shape, BIG)
        eq = prob.rows_eq
        lba[eq] = -g_val[eq]
        uba[eq] = -g_val[eq]
        ec = prob.rows_ecbf
        lba[ec] = -g_val[ec]
        tl = prob.rows_tilt
        uba[tl] = self._tilt_ub - g_val[tl]
        sol = prob.qp(h=self._H, g=grad, a=jac, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        stats = prob.qp.stats()
        dw = sol["x"].full().ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(dw)))
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1)) if isinstance(stats.get("iter_count", -1), int) else -1
        return ok, status, iters, dw

    # --- helpers for callers ----------------------------------------------------------------
    def neighbour_rows(self, slots: list[tuple], *, planar: bool = False) -> np.ndarray:
        """(max_neighbours, NB_FIELDS) from (pos, vel, age_s, share, d_eff_m[, slack_scale]) tuples, nearest
        first; the slack scale defaults to 1. ``planar``: every barrier measures horizontal distance only (a
        landing vehicle makes way sideways, never down), each neighbour a vertical cylinder of radius d_eff."""
        out = np.zeros((self.cfg.max_neighbours, NB_FIELDS))
        out[:, 0] = 1e3  # inactive slots far away (their rows are switched off anyway)
        out[:, 9] = 1.0
        out[:, 10] = 1.0
        out[:, 11] = 0.0 if planar else 1.0
        for j, slot in enumerate(slots[: self.cfg.max_neighbours]):
            p, v, age, share, deff = slot[:5]
            out[j, 0:3] = p
            out[j, 3:6] = v
            out[j, 6] = age
            out[j, 7] = share
            out[j, 8] = 1.0
            out[j, 9] = deff
            out[j, 10] = slot[5] if len(slot) > 5 else 1.0
        return out

    def stage_times_s(self) -> np.ndarray:
        return np.arange(self.cfg.nodes + 1) * self.cfg.dt_s
