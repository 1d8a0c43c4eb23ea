#!/usr/bin/env python3
"""PX4's estimate error in its own logs beside the simulator's px4-sih profile, statistic by statistic.

    python tools/px4_estimator_fit.py runs/px4-check-* runs/px4-swarm-*

reads every ``.ulg`` under the folders given (the PX4 checks' runs, docs/px4.md), takes PX4's estimate
against SIH's truth on PX4's clock (``px4_conformance.ulog_error_track``), and prints, for PX4 and for the
simulator's profile (``sim.realism.ESTIMATOR_PROFILES["px4-sih"]``, many vehicles, armed 10 s after start as
PX4 is): the height error at arming; the error in the air as the daemon flies it (height zeroed on the pad,
docs/flight.md#zeroed-on-the-pad) and raw; the height error's change over 1 s and its spread over 5, 10 and
20 s from arming. It is what the profile in sim/realism.py was fitted to (docs/simulator.md); a profile
change is judged by this table. Needs pyulog (``pip install -e '.[px4]'``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from px4_conformance import ulog_error_track  # noqa: E402

from sim.realism import ESTIMATOR_PROFILES, EstimatorDrift  # noqa: E402

LAGS_S = (5.0, 10.0, 20.0)


def stats(tracks) -> dict:
    """tracks: (t_s, err (n, 3), i_arm, in_air) per flight -> the table's figures."""
    pad, zeroed, raw, h, step1 = [], [], [], [], []
    change = {lag: [] for lag in LAGS_S}
    for t, err, i_arm, air in tracks:
        ez = err[:, 2]
        pad.append(ez[i_arm])
        zeroed.append(np.hypot(np.hypot(err[air, 0], err[air, 1]), ez[air] - ez[i_arm]))
        raw.append(np.linalg.norm(err[air], axis=1))
        h.append(np.hypot(err[air, 0], err[air, 1]))
        ta, za = t[air], ez[air]
        k = np.searchsorted(ta, ta + 1.0)
        ok = k < len(ta)
        step1.append(np.abs(za[k[ok]] - za[ok]))
        for lag in LAGS_S:
            j = int(np.searchsorted(t, t[i_arm] + lag))
            if j < len(t) and air[j]:
                change[lag].append(ez[j] - ez[i_arm])
    q = lambda a: "/".join(f"{x:.2f}" for x in np.percentile(np.concatenate(a), [50, 95, 99]))  # noqa: E731
    return {"flights": len(tracks), "height at arming, std": f"{np.std(pad):.2f}",
            "3-D in the air, zeroed: p50/p95/p99": q(zeroed), "3-D in the air, raw: p50/p95/p99": q(raw),
            "horizontal in the air: p50/p95/p99": q(h), "height change over 1 s: p50/p95/p99": q(step1),
            **{f"height change {lag:g} s from arming, std": f"{np.std(change[lag]):.2f}" for lag in LAGS_S}}


def simulated(n: int = 2000, seed: int = 0, dt_s: float = 0.02, arm_s: float = 10.0, air_s: float = 30.0):
    """The profile's error for n vehicles, as tracks shaped like the logs' (armed at arm_s, in the air from
    2.3 s later for air_s)."""
    d = EstimatorDrift(ESTIMATOR_PROFILES["px4-sih"], n, np.random.default_rng(seed))
    t = np.arange(0.0, arm_s + air_s + 2.0, dt_s)
    err = np.empty((len(t), n, 3))
    for k in range(len(t)):
        err[k] = d.position_error
        d.step(dt_s)
    i_arm = int(arm_s / dt_s)
    air = (t >= arm_s + 2.3) & (t <= arm_s + air_s)
    return [(t, err[:, i], i_arm, air) for i in range(n)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="folders holding PX4 logs (searched for *.ulg)")
    args = ap.parse_args(argv)
    logs = sorted({f for r in args.runs for f in r.rglob("*.ulg")})
    if not logs:
        print(f"no .ulg under {', '.join(map(str, args.runs))}", file=sys.stderr)
        return 2
    tracks = []
    for f in logs:
        try:
            tracks.append(ulog_error_track(f))
        except ValueError as e:
            print(f"skipped {f}: {e}", file=sys.stderr)
    if not tracks:
        print("no log with a flight in it", file=sys.stderr)
        return 2
    px4, sim = stats(tracks), stats(simulated())
    print(f"| | PX4 ({px4['flights']} flights) | simulator px4-sih ({sim['flights']} vehicles) |\n|---|---|---|")
    for k in px4:
        if k != "flights":
            print(f"| {k} | {px4[k]} m | {sim[k]} m |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
