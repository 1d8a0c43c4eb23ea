"""Minimum-jerk (quintic) reference from the current state to a subgoal at rest.

Sans-I/O: a :class:`MinJerk` is planned from (p0, v0, a0) at a start time and sampled
at any time; the controller re-plans it from its current state whenever a new subgoal
arrives. Each axis is the quintic that meets position, velocity and acceleration at
both ends; the duration is the smallest T >= T_min whose peak speed stays within
max(v_max, ||v0||) and whose peak acceleration stays within a_ref (docs/design.md §4).
Rest to rest without the acceleration limit that is T = 1.875 d / v_max.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_SAMPLES = np.linspace(0.0, 1.0, 81)


def _coefficients(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, pf: np.ndarray, t: float) -> np.ndarray:
    """(6, 3) quintic coefficients c[k] of tau^k, tau in seconds from the start."""
    d = pf - p0 - v0 * t - 0.5 * a0 * t * t
    dv = -v0 - a0 * t
    da = -a0
    c3 = (10.0 * d - 4.0 * dv * t + 0.5 * da * t * t) / t**3
    c4 = (-15.0 * d + 7.0 * dv * t - da * t * t) / t**4
    c5 = (6.0 * d - 3.0 * dv * t + 0.5 * da * t * t) / t**5
    return np.stack([p0, v0, 0.5 * a0, c3, c4, c5])


def _derivatives(c: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tau = tau[:, None]
    p = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
    v = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
    a = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
    return p, v, a


@dataclass(frozen=True)
class MinJerk:
    start_s: float
    duration_s: float
    coeffs: np.ndarray  # (6, 3)
    goal_ned_m: np.ndarray

    @classmethod
    def plan(cls, start_s: float, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, goal_ned_m: np.ndarray, *,
             v_max_mps: float, a_ref_mps2: float, t_min_s: float = 0.5) -> MinJerk:
        p0, v0, a0, pf = (np.asarray(x, dtype=float).reshape(3) for x in (p0, v0, a0, goal_ned_m))
        if not all(np.all(np.isfinite(x)) for x in (p0, v0, a0, pf)):
            raise ValueError("min-jerk plan: non-finite input")
        if v_max_mps <= 0 or a_ref_mps2 <= 0 or t_min_s <= 0:
            raise ValueError("min-jerk plan: v_max, a_ref and T_min must be positive")
        v_lim = max(v_max_mps, float(np.linalg.norm(v0))) * (1.0 + 1e-6)
        t_cap = max(4.0 * t_min_s, 3.0 * 1.875 * float(np.linalg.norm(pf - p0)) / v_max_mps + 2.0)

        def ok(t: float, a_start: np.ndarray) -> bool:
            _, v, a = _derivatives(_coefficients(p0, v0, a_start, pf, t), _SAMPLES * t)
            a_lim = max(a_ref_mps2, float(np.linalg.norm(a_start))) * (1.0 + 1e-6)
            return np.max(np.linalg.norm(v, axis=1)) <= v_lim and np.max(np.linalg.norm(a, axis=1)) <= a_lim

        # An initial acceleration that pushes the speed past the limit can make every T
        # infeasible; then the plan starts from zero acceleration, and if even that fails
        # (a very fast start), the longest duration considered is used.
        if not ok(t_cap, a0):
            a0 = np.zeros(3)
        if ok(t_min_s, a0):
            t = t_min_s
        elif not ok(t_cap, a0):
            t = t_cap
        else:
            lo, hi = t_min_s, t_cap
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if ok(mid, a0) else (mid, hi)
            t = hi
        return cls(start_s, t, _coefficients(p0, v0, a0, pf, t), pf)

    @classmethod
    def hold(cls, start_s: float, pos_ned_m: np.ndarray) -> MinJerk:
        p = np.asarray(pos_ned_m, dtype=float).reshape(3)
        c = np.zeros((6, 3))
        c[0] = p
        return cls(start_s, 1e-9, c, p)

    def sample(self, t_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc) each (n, 3) at absolute times ``t_s``; held at the goal after the end."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float)) - self.start_s
        tau = np.clip(t, 0.0, self.duration_s)
        p, v, a = _derivatives(self.coeffs, tau)
        done = t >= self.duration_s
        if np.any(done):
            p[done] = self.goal_ned_m
            v[done] = 0.0
            a[done] = 0.0
        return p, v, a

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def peak(traj: MinJerk, n: int = 200) -> tuple[float, float]:
    """(peak speed, peak acceleration norm) of a plan, for tests and the docs."""
    t = traj.start_s + np.linspace(0.0, traj.duration_s, n)
    _, v, a = traj.sample(t)
    return float(np.max(np.linalg.norm(v, axis=1))), float(np.max(np.linalg.norm(a, axis=1)))

