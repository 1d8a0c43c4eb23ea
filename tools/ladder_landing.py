"""The failure ladder's own landing, measured: touchdown speeds and times when the NMPC fails on every tick.

    python tools/ladder_landing.py [--seeds 3300-3315] [--rate-hz 25 100] [--estimator mocap px4-sih]
                                   [--skip-slots 0] [--out ladder.json]

One vehicle in the lockstep flight harness (real MAVLink bytes, the simulator's PX4 land detector), realism on
(gusts 1 m/s), hovers at 2 m; then every solve fails: shifted, braking for ``ladder.brake_s``, and the LANDING
rung's braking descent at the crawl speed down to the landing's contact test, spool-down and disarm.
``--skip-slots K`` ticks the session once every K + 1 slots (a loaded host that skips slots), with the controller
still configured for the full rate. Per run: the largest true touchdown speed (|v|, every axis, every contact),
its vertical and horizontal parts at first contact, the time from the first failure to disarm, and how it ended.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

from stress.flight_lockstep import ladder_landing


def seed_range(text: str) -> list[int]:
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes FIRST-LAST or one seed, not {text!r}") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(f"--seeds {text}: LAST is below FIRST")
    return list(range(lo, hi + 1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=seed_range, default=seed_range("3300-3315"))
    ap.add_argument("--rate-hz", type=float, nargs="+", default=[25.0, 100.0])
    ap.add_argument("--estimator", nargs="+", default=["mocap", "px4-sih"], choices=["mocap", "px4-sih"])
    ap.add_argument("--skip-slots", type=int, default=0, help="tick once every K + 1 slots (default 0)")
    ap.add_argument("--out", help="write every run as JSON here")
    a = ap.parse_args(argv)
    if a.skip_slots < 0 or any(not 20.0 <= r <= 250.0 for r in a.rate_hz):
        ap.error("--skip-slots must be >= 0 and --rate-hz in [20, 250]")
    cells = []
    for rate in a.rate_hz:
        for est in a.estimator:
            runs = [ladder_landing(seed, rate, est, a.skip_slots).record() for seed in a.seeds]
            td = [r["touchdown_max_mps"] for r in runs]
            cell = {"rate_hz": rate, "estimator": est, "skip_slots": a.skip_slots, "runs": runs,
                    "landed": sum(r["end"] == "landed" for r in runs),
                    "over_0_5": sum(t > 0.5 for t in td), "touchdown_max_mps": max(td, default=None),
                    "touchdown_median_mps": statistics.median(td) if td else None}
            cells.append(cell)
            print(f"{rate:g} Hz {est}: landed {cell['landed']}/{len(runs)}, touchdown median "
                  f"{cell['touchdown_median_mps']:.2f} max {cell['touchdown_max_mps']:.2f} m/s, over 0.5: "
                  f"{cell['over_0_5']}/{len(td)}, PX4 Land {sum(r['px4_land'] for r in runs)}",
                  flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(cells, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
