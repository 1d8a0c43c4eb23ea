"""``swarmd bench stress``: the lockstep harness's speed, simulated seconds per wall second, on one core.

For each team size and control rate, one harness run of ``--sim-s`` simulated seconds of the circle task
(from the ground: take-off, rounds, flight), several repeats, median and worst reported. The harness runs in
this process only (one core); ``swarmd stress --jobs`` runs one per core.
"""

from __future__ import annotations

import argparse
import statistics
import time


def _speed(agents: int, rate_hz: float, sim_s: float, seed: int) -> float:
    from stress.harness import LockstepSwarm
    from stress.scenario import load_scenario

    sc = load_scenario("smoke", [f"agents={agents}", f"control.rate_hz={rate_hz}", "time_limit_s=60"])
    h = LockstepSwarm(sc, "circle", 0.0, seed)
    t0 = time.perf_counter()
    while h.now_s < sim_s and h.step():
        pass
    return h.now_s / (time.perf_counter() - t0)


def main(argv: list[str]) -> int:
    from bench.cli import write_results

    p = argparse.ArgumentParser(prog="swarmd bench stress", description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, nargs="+", default=[10, 50])
    p.add_argument("--rates", type=float, nargs="+", default=[20.0, 100.0])
    p.add_argument("--sim-s", type=float, default=15.0, help="simulated seconds per run")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="bench_results")
    a = p.parse_args(argv)
    rows = []
    for n in a.agents:
        for rate in a.rates:
            speeds = [_speed(n, rate, a.sim_s, 2000 + k) for k in range(a.repeats)]
            rows.append({"agents": n, "rate_hz": rate, "sim_s": a.sim_s, "speeds_x_real_time": speeds,
                         "median_x": round(statistics.median(speeds), 3), "min_x": round(min(speeds), 3)})
            print(f"[bench stress] {n} drones, {rate:g} Hz: {rows[-1]['median_x']:.2f}x real time (median of "
                  f"{a.repeats}, worst {rows[-1]['min_x']:.2f}x)", flush=True)
    head = ["| drones | control (Hz) | simulated s per wall s, median | worst |", "|---|---|---|---|"]
    table = "\n".join(head + [f"| {r['agents']} | {r['rate_hz']:g} | {r['median_x']:.2f} | {r['min_x']:.2f} |"
                              for r in rows])
    write_results(a.out, "stress", {"rows": rows, "note": "one core, compute = zero, circle from the ground"}, table)
    print(table)
    return 0
