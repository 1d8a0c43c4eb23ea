"""Compare the braking fallback's rule with plain braking and with the rule it replaced, on random encounters.

    python tools/braking_compare.py [--n 3000] [--seed 0]

Each encounter: the vehicle at the origin moving at up to 2 m/s, 1-6 neighbours within 3 m (at least 0.5 m
away) moving at up to 2 m/s, all in one horizontal plane; plain braking is a = -3 v. Reported: the worst
closing speed after 0.2 s for each rule, and how often each is worse than plain braking.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from flight.braking import closing_speeds_mps, min_max_closing_accel
from flight.safety import SafetyConfig, design

A_MAX = 9.81 * math.tan(math.radians(45.0))
H = 0.2


def worst(p, v, a, nbp, nbv):
    return max(0.0, float(np.max(closing_speeds_mps(p, v + H * a, nbp, nbv))))


def clamp(a):
    a = np.array(a, float)
    n = np.linalg.norm(a[:2])
    if n > A_MAX:
        a[:2] *= A_MAX / n
    return a


def sequential_projection(p, v, nbp, nbv, a, d, k0, k1):
    """The rule used before: one ECBF projection per neighbour in turn, then the tilt clamp."""
    a = np.array(a, float)
    for pj, vj in zip(nbp, nbv):
        pr, vr = p - pj, v - vj
        h = pr @ pr - d * d
        need = -(2 * vr @ vr + k1 * 2 * pr @ vr + k0 * h)
        if 2 * pr @ a < need:
            a = a + (need - 2 * pr @ a) / max(4 * pr @ pr, 1e-6) * 2 * pr
    return clamp(a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ecbf = design(SafetyConfig(), v_max_mps=2.0, tilt_max_deg=45.0, control_period_s=0.01)
    rng = np.random.default_rng(args.seed)
    rows = {"plain": [], "sequential": [], "min_max": []}
    for _ in range(args.n):
        p, v = np.zeros(3), np.r_[rng.uniform(-2, 2, 2), 0.0]
        k = int(rng.integers(1, 7))
        nbp = np.c_[rng.uniform(-3, 3, (k, 2)), np.zeros(k)]
        nbp = nbp[np.linalg.norm(nbp, axis=1) > 0.5]
        if not len(nbp):
            continue
        nbv = np.c_[rng.uniform(-2, 2, (len(nbp), 2)), np.zeros(len(nbp))]
        ab = -3.0 * v
        rows["plain"].append(worst(p, v, clamp(ab), nbp, nbv))
        rows["sequential"].append(worst(p, v, sequential_projection(p, v, nbp, nbv, ab, ecbf.d_eff_m, ecbf.k0,
                                                                    ecbf.k1), nbp, nbv))
        rows["min_max"].append(worst(p, v, min_max_closing_accel(p, v, nbp, nbv, ab, A_MAX, H), nbp, nbv))
    plain = np.array(rows["plain"])
    out = {"encounters": len(plain), "seed": args.seed}
    for name, vals in rows.items():
        vals = np.array(vals)
        out[name] = {"worst_closing_mean_mps": round(float(vals.mean()), 3),
                     "worst_closing_p99_mps": round(float(np.quantile(vals, 0.99)), 3),
                     "worse_than_plain": int(np.sum(vals > plain + 1e-9))}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
