"""The braking fallback's choice of acceleration, sans-I/O: the smallest largest closing speed under the tilt limit.

When the NMPC cannot serve a tick the failure ladder brakes (docs/design.md §9). Braking alone ignores the
neighbours, and projecting the braking acceleration away from each neighbour in turn and then clamping it to
the tilt limit can undo the projection. Here the horizontal acceleration is chosen in one step:

1. among the accelerations the tilt limit allows (``|a_h| <= a_max``), the smallest possible value of the
   largest closing speed to any neighbour after ``horizon_s`` (closing speeds below zero count as zero);
2. among those, the one closest to the plain braking acceleration, so that with nobody closing the vehicle
   simply brakes.

Closing speed is ``-(p - p_j) . (v - v_j) / |p - p_j|`` (positive when the distance shrinks), in 3-D, with the
vertical acceleration fixed by the caller (altitude hold or descent). Both steps are exact: the minimum of a
piecewise-affine convex function over a disc, and the projection onto a disc cut by half-planes, each lie at
one of a finite set of candidate points (active sets), which are enumerated (at most 6 neighbours: a few
hundred candidates, numpy, well under a millisecond).
"""

from __future__ import annotations

import itertools

import numpy as np

_TOL = 1e-9


def closing_speeds_mps(p: np.ndarray, v: np.ndarray, nb_pos: np.ndarray, nb_vel: np.ndarray) -> np.ndarray:
    """Closing speed to each neighbour (positive = approaching), shape (n,)."""
    pr = np.asarray(p, float) - np.asarray(nb_pos, float).reshape(-1, 3)
    vr = np.asarray(v, float) - np.asarray(nb_vel, float).reshape(-1, 3)
    dist = np.maximum(np.linalg.norm(pr, axis=1), 1e-9)
    return -np.einsum("ij,ij->i", pr, vr) / dist


def _affine_closing(p, v, nb_pos, nb_vel, a_z: float, horizon_s: float):
    """Closing speed after horizon_s as b - G @ a_h, for each neighbour."""
    pr = p - nb_pos
    n = pr / np.maximum(np.linalg.norm(pr, axis=1), 1e-9)[:, None]
    c0 = -np.einsum("ij,ij->i", n, v - nb_vel)
    b = c0 - horizon_s * n[:, 2] * a_z
    g = horizon_s * n[:, :2]
    return b, g


def _circle_line(g: np.ndarray, h: float, r: float) -> list[np.ndarray]:
    """Points a with g . a = h and |a| = r."""
    gg = float(g @ g)
    if gg < 1e-18:
        return []
    foot = g * (h / gg)
    rest = r * r - float(foot @ foot)
    if rest < 0:
        return []
    t = np.array([-g[1], g[0]]) / np.sqrt(gg)
    s = np.sqrt(rest)
    return [foot + s * t, foot - s * t]


def _line_line(g1, h1, g2, h2) -> np.ndarray | None:
    det = g1[0] * g2[1] - g1[1] * g2[0]
    if not abs(det) > 1e-12:
        return None
    return np.array([h1 * g2[1] - h2 * g1[1], g1[0] * h2 - g2[0] * h1]) / det


def _objective(b: np.ndarray, g: np.ndarray, a: np.ndarray) -> float:
    return max(0.0, float(np.max(b - g @ a))) if len(b) else 0.0


def _min_max(b: np.ndarray, g: np.ndarray, r: float, extra: list[np.ndarray]) -> float:
    """min over |a| <= r of max(0, max_j b_j - g_j . a) (exact, by active sets)."""
    cands = list(extra)
    n = len(b)
    for j in range(n):  # one function active, minimised on the circle
        gn = np.linalg.norm(g[j])
        if gn > 1e-12:
            cands.append(r * g[j] / gn)
    # the floor 0 is the function 0 - 0 . a: pairs and triples include it
    bb = np.concatenate([b, [0.0]])
    gg = np.vstack([g, np.zeros((1, 2))])
    for i, k in itertools.combinations(range(n + 1), 2):  # two equal on the circle
        cands += _circle_line(gg[i] - gg[k], float(bb[i] - bb[k]), r)
    for i, k, m in itertools.combinations(range(n + 1), 3):  # three equal at a vertex inside the disc
        a = _line_line(gg[i] - gg[k], float(bb[i] - bb[k]), gg[i] - gg[m], float(bb[i] - bb[m]))
        if a is not None and a @ a <= r * r * (1 + 1e-12):
            cands.append(a)
    return min(_objective(b, g, a) for a in cands)


def _project(target: np.ndarray, g: np.ndarray, h: np.ndarray, r: float) -> np.ndarray | None:
    """The point closest to target with g_j . a >= h_j for every j and |a| <= r, or None if there is none."""
    lines = list(zip(g, h))
    cands = [target]
    tn = np.linalg.norm(target)
    cands.append(target * (r / tn) if tn > r else target)
    for gj, hj in lines:
        gg = float(gj @ gj)
        if gg > 1e-18:
            cands.append(target + gj * ((hj - gj @ target) / gg))
        cands += _circle_line(gj, float(hj), r)
    for (g1, h1), (g2, h2) in itertools.combinations(lines, 2):
        a = _line_line(g1, h1, g2, h2)
        if a is not None:
            cands.append(a)
    best, best_d = None, np.inf
    for a in cands:
        if a @ a > r * r * (1 + 1e-9) + 1e-12:
            continue
        if len(h) and np.any(g @ a < h - 1e-7):
            continue
        d = float((a - target) @ (a - target))
        if d < best_d:
            best, best_d = a, d
    return best


def closing_allowance_mps(p: np.ndarray, nb_pos: np.ndarray, radius_m: np.ndarray, brake_mps2: float) -> np.ndarray:
    """The closing speed each neighbour may keep: what braking at ``brake_mps2`` sheds within the gap to its
    radius, sqrt(2 a gap); 0 at or inside the radius."""
    gap = np.linalg.norm(np.asarray(p, float) - np.asarray(nb_pos, float).reshape(-1, 3), axis=1) - np.asarray(
        radius_m, float).reshape(-1)
    return np.sqrt(2.0 * brake_mps2 * np.maximum(gap, 0.0))


def min_max_closing_accel(p: np.ndarray, v: np.ndarray, nb_pos: np.ndarray, nb_vel: np.ndarray,
                          a_brake: np.ndarray, a_max_h_mps2: float, horizon_s: float,
                          allowance_mps: np.ndarray | None = None) -> np.ndarray:
    """The fallback's 3-D acceleration: a_brake's vertical part, a horizontal part as the module docstring says.

    ``a_brake`` is the plain braking acceleration (NED); the result's horizontal norm never exceeds
    ``a_max_h_mps2`` and its largest closing speed after ``horizon_s`` never exceeds that of ``a_brake`` clamped
    to the tilt limit. ``allowance_mps`` (per neighbour, :func:`closing_allowance_mps`): closing speed that counts
    as none; without it every neighbour in the set counts whatever its distance, and a landing cluster's late
    beacons (0.6 s) made a braking vehicle 6-8 m from all of them accelerate at the tilt limit to 3.9 m/s.
    """
    p = np.asarray(p, float)
    v = np.asarray(v, float)
    nb_pos = np.asarray(nb_pos, float).reshape(-1, 3)
    nb_vel = np.asarray(nb_vel, float).reshape(-1, 3)
    a_brake = np.asarray(a_brake, float)
    r = float(a_max_h_mps2)
    ah = a_brake[:2].copy()
    n_ah = np.linalg.norm(ah)
    if n_ah > r:
        ah *= r / n_ah
    out = np.array([ah[0], ah[1], a_brake[2]])
    if len(nb_pos) == 0:
        return out
    b, g = _affine_closing(p, v, nb_pos, nb_vel, float(a_brake[2]), horizon_s)
    if allowance_mps is not None:
        b = b - np.asarray(allowance_mps, float).reshape(-1)
    if _objective(b, g, ah) <= _TOL:
        return out  # nobody is closing under plain braking
    best = _min_max(b, g, r, [ah])
    # among the minimisers, the closest to plain braking: b_j - g_j . a <= best  <=>  g_j . a >= b_j - best
    a = _project(ah, g, b - best - 1e-9, r)
    if a is None:  # numerically at the edge: the minimiser itself
        a = ah if _objective(b, g, ah) <= best + 1e-9 else None
    if a is None:
        cands = [r * gj / np.linalg.norm(gj) for gj in g if np.linalg.norm(gj) > 1e-12] + [ah]
        a = min(cands, key=lambda c: _objective(b, g, c))
    return np.array([a[0], a[1], a_brake[2]])
