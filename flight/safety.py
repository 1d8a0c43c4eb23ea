"""The ECBF design: inflated radius, gains, the safety set and symmetry breaking.

The calculation is written out in docs/flight.md#safety; this module is that calculation,
so the numbers in the docs and in the controller are the same numbers.

Barrier h = ||p_ij||^2 - d_eff^2 with the exponential CBF row h'' + k1 h' + k0 h >= 0,
written as psi1 = h' + p1 h and psi1' + p2 psi1 >= 0 (k1 = p1 + p2, k0 = p1 p2). On the
boundary psi1 = 0 the row asks for the radial relative acceleration

    r''_req(r) = p1^2 (r^4 - d^4) / (4 r^3),

which grows with r up to the distance r_c where psi1 = 0 meets the closing speed
v_c = 2 v_max (p1 (r_c^2 - d^2) = 2 v_c r_c). Each robot supplies half (reciprocal
responsibility), so p1 is chosen so that r''_req(r_c) / 2 stays below the deceleration one
robot can deliver under the tilt bound once its attitude lag is paid for:
a_eff = a_tilt v_max / (v_max + 2 a_tilt tau), a_tilt = g tan(tilt_max), where the lag tau is
PX4's attitude response plus one control period (a setpoint is held that long before the next
one can react), so a slower control rate gets gentler gains and an earlier barrier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.airframe import GRAVITY_MPS2

# The p99 3-D position-estimate error against truth, per estimator, rounded up: "mocap" (2-cm white noise, the
# paper's motion capture); "px4-sih": PX4 v1.16 EKF2 on SIH's simulated GPS/baro against SIH's truth in PX4's own
# log, with the height zeroed on the pad as the session does (docs/flight.md#estimation: per-flight 3-D p99
# 0.44-0.98 m over 48 flights, 0.88 m over all their samples; the simulator's px4-sih profile 0.94 m).
ESTIMATE_P99_M = {"mocap": 0.025, "px4-sih": 1.0}


@dataclass(frozen=True)
class SafetyConfig:
    """The safety-specific settings; v_max, the horizon and the tilt bound come from the controller
    and the NMPC (one value each, passed to :func:`design`)."""

    d_safe_m: float = 0.5
    attitude_lag_s: float = 0.29  # time to reach a commanded tilt through PX4's loops (sim-step bench: 0.25 s)
    clock_offset_bound_s: float = 0.020  # docs/design.md §3 takeoff limit
    tracking_margin_m: float = 0.05  # inner-loop tracking error bound (docs/flight.md#tracking)
    discretization_margin_m: float = 0.05  # 100 Hz solves, 0.1 s prediction stages
    # The position estimate's error against truth, budgeted for this vehicle and for a neighbour (the barrier
    # sees both estimates). Each must be at least the p99 3-D error measured for the estimator the swarm flies
    # on (ESTIMATE_P99_M, docs/flight.md#estimation); the estimate's own reported covariance may only enlarge it.
    estimator: str = "mocap"
    estimate_error_self_m: float = 0.025
    estimate_error_neighbour_m: float = 0.025
    neighbour_accel_mps2: float = 5.0  # bound on a neighbour's acceleration, for the age margin
    gain_fraction: float = 0.8  # p1 at this fraction of the largest feasible value
    share: float = 0.5  # reciprocal responsibility; 1.0 toward a neighbour not running its ECBF
    # a lost neighbour (beacons stopped) is predicted as PX4 flies it on offboard loss: its last setpoint for
    # COM_OF_LOSS_T plus the failover delay (0.66 s measured on PX4 SIH at 0.5 s; the simulator 0.75 s), coasting
    # at its last velocity, then Hold braking it to a stop
    lost_hold_s: float = 0.75
    lost_brake_mps2: float = 3.0
    # how far a lost vehicle may be from that prediction: the prediction knows only its last velocity, while
    # PX4 keeps flying its last setpoint until the failover (a held tilt and thrust: up to 3 m/s faster and
    # 1.2 m higher at the failover), and Hold wanders in gusts (±1 m in the simulator's realism profile).
    # Measured in the lockstep kill scenario on 40 validation runs: horizontal error median 1.8 m, p90 2.8 m,
    # max 3.13 m; 2.8 m here with the stopping envelope gives a cap of 4.02 m, 3.47 m beyond d_safe + budget
    lost_wander_m: float = 2.8

    def __post_init__(self) -> None:
        for name in ("d_safe_m", "attitude_lag_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"safety.{name} must be > 0")
        if not (0.0 <= self.lost_hold_s <= 5.0 and self.lost_brake_mps2 > 0 and 0.0 <= self.lost_wander_m <= 10.0):
            raise ValueError("safety.lost_hold_s must be in [0, 5] s, safety.lost_brake_mps2 > 0 and "
                             "safety.lost_wander_m in [0, 10] m")
        if not 0.0 < self.gain_fraction <= 1.0 or not 0.0 < self.share <= 1.0:
            raise ValueError("safety.gain_fraction and safety.share must be in (0, 1]")
        floor = ESTIMATE_P99_M.get(self.estimator)
        if floor is None:
            raise ValueError(f"safety.estimator must be one of {sorted(ESTIMATE_P99_M)}, got {self.estimator!r}")
        for name in ("estimate_error_self_m", "estimate_error_neighbour_m"):
            if getattr(self, name) < floor:
                raise ValueError(f"safety.{name} = {getattr(self, name):g} m is below the {self.estimator!r} "
                                 f"estimator's measured p99 error of {floor:g} m (docs/flight.md#estimation)")

    @classmethod
    def for_estimator(cls, estimator: str, error_m: float = 0.0, **kw) -> SafetyConfig:
        """Both budgets at ``error_m`` (0: the estimator's measured p99, the smallest allowed)."""
        e = error_m or ESTIMATE_P99_M.get(estimator, 0.0)
        return cls(estimator=estimator, estimate_error_self_m=e, estimate_error_neighbour_m=e, **kw)

    @property
    def estimate_margin_m(self) -> float:
        return self.estimate_error_self_m + self.estimate_error_neighbour_m


@dataclass(frozen=True)
class EcbfDesign:
    d_eff_m: float
    p1: float
    p2: float
    a_tilt_mps2: float
    a_eff_mps2: float
    r_c_m: float
    demand_per_robot_mps2: float
    sensing_radius_m: float

    @property
    def k1(self) -> float:
        return self.p1 + self.p2

    @property
    def k0(self) -> float:
        return self.p1 * self.p2

    def age_margin_m(self, age_s: float, cfg: SafetyConfig) -> float:
        """Constant-velocity prediction error over a neighbour state's age, plus the clock bound."""
        age = max(0.0, age_s) + cfg.clock_offset_bound_s
        return 0.5 * cfg.neighbour_accel_mps2 * age * age

    def lost_radius_m(self, age_s: float, cfg: SafetyConfig, v_max_mps: float) -> float:
        """Radius around a lost neighbour's predicted stop: it grows with the age like a fresh one's margin,
        but is capped at d_safe + its stopping envelope (from v_max) + its wander + the estimate budget, so the others'
        barriers stay satisfiable however long it has been silent (docs/design.md §9)."""
        cap = cfg.d_safe_m + v_max_mps * v_max_mps / (2.0 * cfg.lost_brake_mps2) + cfg.lost_wander_m \
            + cfg.estimate_margin_m
        return max(self.d_eff_m, min(self.d_eff_m + self.age_margin_m(age_s, cfg), cap))

    def as_dict(self) -> dict:
        return {k: round(v, 4) for k, v in self.__dict__.items()} | {"k0": round(self.k0, 4),
                                                                      "k1": round(self.k1, 4)}


def _r_c(p1: float, d: float, v_c: float) -> float:
    return (v_c + math.sqrt(v_c * v_c + p1 * p1 * d * d)) / p1


def _demand(p1: float, d: float, v_c: float) -> float:
    r = _r_c(p1, d, v_c)
    return p1 * p1 * (r**4 - d**4) / (4.0 * r**3)


def design(cfg: SafetyConfig = SafetyConfig(), *, v_max_mps: float = 2.0, horizon_s: float = 1.5,
           tilt_max_deg: float = 45.0, control_period_s: float = 0.01) -> EcbfDesign:
    if not (v_max_mps > 0 and horizon_s > 0 and 0 < tilt_max_deg < 90 and 0 < control_period_s <= 0.1):
        raise ValueError("ECBF design: v_max and the horizon must be > 0, the tilt bound in (0, 90) deg and "
                         "the control period in (0, 0.1] s")
    d_eff = (cfg.d_safe_m + v_max_mps * cfg.clock_offset_bound_s + cfg.tracking_margin_m
             + cfg.discretization_margin_m + cfg.estimate_margin_m)
    a_tilt = GRAVITY_MPS2 * math.tan(math.radians(tilt_max_deg))
    lag_s = cfg.attitude_lag_s + control_period_s
    a_eff = a_tilt * v_max_mps / (v_max_mps + 2.0 * a_tilt * lag_s)
    v_c = 2.0 * v_max_mps
    lo, hi = 1e-3, 50.0  # demand/2 grows monotonically with p1: bisect for demand/2 = a_eff
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if 0.5 * _demand(mid, d_eff, v_c) <= a_eff else (lo, mid)
    p1 = cfg.gain_fraction * lo
    sensing = cfg.d_safe_m + 2.0 * v_max_mps * horizon_s
    r_c = _r_c(p1, d_eff, v_c)
    if r_c > sensing:
        raise ValueError(f"ECBF design: a robot closing at 2 v_max must be seen by {r_c:.2f} m, beyond the "
                         f"safety-set radius {sensing:.2f} m; lower v_max or raise the tilt bound")
    return EcbfDesign(d_eff_m=d_eff, p1=p1, p2=p1, a_tilt_mps2=a_tilt, a_eff_mps2=a_eff, r_c_m=r_c,
                      demand_per_robot_mps2=0.5 * _demand(p1, d_eff, v_c), sensing_radius_m=sensing)


def safety_set(own_pos_ned_m: np.ndarray, others_pos_ned_m: np.ndarray, radius_m: float, limit: int) -> np.ndarray:
    """Indices of the robots within ``radius_m``, nearest first, at most ``limit`` (docs/design.md §5)."""
    if len(others_pos_ned_m) == 0:
        return np.zeros(0, dtype=int)
    dist = np.linalg.norm(np.asarray(others_pos_ned_m) - own_pos_ned_m, axis=1)
    order = np.argsort(dist, kind="stable")
    return order[dist[order] <= radius_m][:limit]


def right_hand_offset(own_pos_ned_m: np.ndarray, own_vel_ned_mps: np.ndarray, others_pos_ned_m: np.ndarray,
                      others_vel_ned_mps: np.ndarray, *, clear_m: float, horizon_s: float, gain_m: float) -> np.ndarray:
    """A lateral reference offset that breaks symmetric encounters: everyone keeps right.

    For each neighbour whose constant-velocity closest approach lies within ``horizon_s``
    and closer than ``clear_m``, shift the reference to the right of our motion relative
    to it, more for nearer and sooner encounters. Everyone applying the same rule turns a
    head-on or antipodal deadlock into a roundabout (in the north-east plane).
    """
    out = np.zeros(3)
    for pj, vj in zip(np.asarray(others_pos_ned_m), np.asarray(others_vel_ned_mps)):
        r = pj[:2] - own_pos_ned_m[:2]
        w = own_vel_ned_mps[:2] - vj[:2]
        ww = float(w @ w)
        if ww < 0.04:  # slower than 0.2 m/s relative: no encounter to resolve
            continue
        t_star = float(r @ w) / ww
        if not 0.0 < t_star < horizon_s:
            continue
        miss = float(np.hypot(*(r - w * t_star)))
        if miss >= clear_m:
            continue
        w_hat = w / math.sqrt(ww)
        weight = (1.0 - miss / clear_m) * min(1.0, t_star / 0.5) * (1.0 - t_star / horizon_s)
        out[:2] += gain_m * weight * np.array([-w_hat[1], w_hat[0]])  # right of the relative motion
    norm = float(np.hypot(out[0], out[1]))
    if norm > gain_m:
        out *= gain_m / norm
    return out


def keep_out(p_ref_ned_m: np.ndarray, v_ref_ned_mps: np.ndarray, own_pos_ned_m: np.ndarray,
             centres_ned_m: np.ndarray, radii_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Move reference samples out of static obstacles (a lost neighbour stopped in Hold, a landed one) in the
    north-east plane, at their own height, and drop the velocity's part into the obstacle.

    The barrier is soft (an exact-penalty slack when no safe plan exists): a reference parked inside an
    obstacle, such as the goal a lost vehicle hovers on, pulls against it for as long as the goal stands, and
    the kill scenario saw that pull win. A reference outside every static obstacle leaves the barrier nothing
    to trade. A vehicle already inside an obstacle (it was near a neighbour when that one went silent, and the
    radius grew over it) is kept from going deeper, not yanked out: the radius is never more than its own
    distance (a partition run pulled vehicles out of their silent neighbours' envelopes at 4.5 m/s, into each
    other). Returns the new positions and velocities, and whether any sample moved."""
    p = np.array(p_ref_ned_m, dtype=float)
    v = np.array(v_ref_ned_mps, dtype=float)
    moved = False
    for c, r in zip(np.asarray(centres_ned_m, dtype=float).reshape(-1, 3), np.asarray(radii_m, dtype=float)):
        r = min(float(r), float(np.linalg.norm(np.asarray(own_pos_ned_m, dtype=float) - c)))
        dz = p[:, 2] - c[2]
        reach = np.sqrt(np.maximum(r * r - dz * dz, 0.0))  # the obstacle's horizontal radius at each height
        off = p[:, :2] - c[:2]
        dist = np.hypot(off[:, 0], off[:, 1])
        inside = dist < reach
        if not inside.any():
            continue
        moved = True
        away = own_pos_ned_m[:2] - c[:2]  # a sample on the centre goes out on our side
        if math.hypot(*away) < 1e-6:
            away = np.array([1.0, 0.0])
        u = np.where(dist[:, None] > 1e-6, off / np.maximum(dist, 1e-12)[:, None], away / math.hypot(*away))
        p[inside, :2] = c[:2] + u[inside] * reach[inside, None]
        inward = np.minimum(np.sum(v[:, :2] * u, axis=1), 0.0)
        v[inside, :2] -= inward[inside, None] * u[inside]
    return p, v, moved
