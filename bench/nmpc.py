"""``swarmd bench nmpc``: ECBF-NMPC step time, and CPU per vehicle of the whole flight stack.

Step time: one SQP-RTI step (QP data + QP + bookkeeping) in a closed loop where the
vehicle flies its own plan toward a goal past neighbours, back to back and paced at
100 Hz, with 0 and 6 active neighbours, for the shipped discretization (15 nodes over
1.5 s) on each QP path (riccati: swarmd's own IPM; direct: hpipm in one C call; casadi:
CasADi's conic), and the alternative discretization (10 nodes). ``--swarm``: 10 ``swarmd
fly`` processes in an antipodal swap against the simulator in real time, CPU per vehicle
and missed ticks, at (100 Hz, 15 nodes) and (50 Hz, 10 nodes) on the QP paths and (25 Hz,
10 nodes).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

ACADOS = {"c_core_ms": 0.36, "from_python_ms": 0.97}  # measured once here, Python 3.12 env (issue text)


def _closed_loop(nodes: int, neighbours: int, steps: int, paced_hz: float | None, qp: str = "direct") -> dict:
    from flight.nmpc import EcbfNmpc, NmpcConfig
    from flight.reference import MinJerk
    from flight.safety import design

    d = design()
    m = EcbfNmpc(cfg=NmpcConfig(nodes=nodes, qp_interface=qp))
    n = m.cfg.nodes
    x = np.zeros(13)
    x[6] = 1.0
    x[2] = -2.0
    lo, hi = np.array([-50.0, -50.0, -30.0]), np.array([50.0, 50.0, 1.0])
    rng = np.random.default_rng(1)
    nb_pos = np.column_stack([rng.uniform(1.0, 7.0, 6), rng.choice([-1.2, 1.2], 6), np.full(6, -2.0)])
    times, qp_times, iters, fails, res_max = [], [], [], 0, []
    t = 0.0
    goal = np.array([8.0, 0.0, -2.0])
    ref = MinJerk.plan(0.0, x[:3], x[3:6], np.zeros(3), goal, v_max_mps=2.0, a_ref_mps2=3.0)
    period = 1.0 / (paced_hz or 100.0)
    next_t = time.perf_counter()
    for k in range(steps + 50):
        tk = t + m.stage_times_s()
        p_ref, v_ref, _ = ref.sample(tk)
        xr = np.zeros((n + 1, 13))
        xr[:, :3], xr[:, 3:6], xr[:, 6] = p_ref, v_ref, 1.0
        near = np.argsort(np.linalg.norm(nb_pos - x[:3], axis=1))[:neighbours]
        slots = [(nb_pos[j], np.zeros(3), 0.02, 0.5, d.d_eff_m) for j in near]
        res = m.step(x, xr, np.full((n, 4), m.hover_u_n), m.neighbour_rows(slots), np.zeros(3), lo, hi,
                     (d.k0, d.k1, d.p1), period)
        if k >= 50:
            times.append(res.solve_s)
            qp_times.append(res.qp_s)
            res_max.append(max(res.qp_res_eq, res.qp_res_ineq))
            iters.append(res.qp_iterations)
            fails += not res.ok
        x = res.state_at(period, m.cfg.dt_s)  # fly the plan
        t += period
        if x[0] > 7.5:  # lap: start again
            x = np.zeros(13)
            x[6], x[2] = 1.0, -2.0
            t = 0.0
            m.w_bar = None
        if paced_hz:
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
    ms = np.array(times) * 1e3
    return {"nodes": nodes, "qp_interface": qp, "neighbours": neighbours,
            "mode": f"paced {paced_hz:g} Hz" if paced_hz else "back to back",
            "steps": steps, "median_ms": round(float(np.median(ms)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3),
            "qp_median_ms": round(float(np.median(qp_times)) * 1e3, 3),
            # None on the casadi path, which reports no residuals
            "qp_residual_max": float(np.max(res_max)) if np.all(np.isfinite(res_max)) else None,
            "qp_iterations_median": float(np.median(iters)), "failed": int(fails), "solver": m.how}


def _swarm(rate_hz: float, nodes: int, base_port: int, qp: str = "direct") -> dict:
    from bench.flight_swarm import antipodal, fly_swarm

    fl = dataclasses.replace(antipodal(10), rate_hz=rate_hz, nodes=nodes, hold_s=5.0, qp_interface=qp)
    ports = {"bind_base_port": base_port, "send_base_port": base_port + 20, "feed.base_port": base_port + 40}
    with tempfile.TemporaryDirectory() as tmp:
        r = fly_swarm(fl, ports, Path(tmp))
    vs = [v for v in r["vehicles"] if v]
    cpu = [v["cpu"].get("flying_core_pct", v["cpu"]["core_pct"]) for v in vs]
    return {"rate_hz": rate_hz, "nodes": nodes, "qp_interface": qp, "vehicles": 10, "completed": len(vs),
            "cpu_pct_per_vehicle_median": round(float(np.median(cpu)), 2) if cpu else None,
            "cpu_pct_total": round(float(np.sum(cpu)), 1) if cpu else None,
            "missed_pct_median": round(float(np.median([v["ticks"]["missed_pct"] for v in vs])), 3) if vs else None,
            "missed_pct_max": max((v["ticks"]["missed_pct"] for v in vs), default=None),
            "fallback_ticks_total": int(sum(v["ticks"]["fallback"] for v in vs)),
            "solve_ms_median": round(float(np.median([v["ticks"]["solve_ms_median"] for v in vs])), 3) if vs else None,
            "reached_all": all(v["reached_s"] is not None for v in vs) and len(vs) == 10,
            "min_separation_m": round(r["sim"]["separation"]["min_distance_m"], 3),
            "motor_saturation_max": max(r["sim"]["motor_saturation_fraction"])}


def main(argv: list[str]) -> int:
    from bench.cli import machine, write_results

    p = argparse.ArgumentParser(prog="swarmd bench nmpc", description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--swarm", action="store_true", help="also fly 10 processes in real time (about 1 minute)")
    p.add_argument("--base-port", type=int, default=34000)
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)
    rows = []
    # the shipped discretization on each QP path (own Riccati IPM, hpipm direct, CasADi's conic), then the
    # alternative discretization on the fastest path
    for nodes, qp in ((15, "riccati"), (15, "direct"), (15, "casadi"), (10, "riccati")):
        for nb in (0, 6):
            for paced in (None, 100.0):
                row = _closed_loop(nodes, nb, args.steps, paced, qp)
                print(f"[bench nmpc] N={nodes} {qp} neighbours={nb} {row['mode']}: median {row['median_ms']} ms, "
                      f"p99 {row['p99_ms']} ms", flush=True)
                rows.append(row)
    swarm = []
    if args.swarm:
        # rows that compare QP paths run back to back: the same host load for the comparison
        for rate, nodes, qp in ((100.0, 15, "riccati"), (100.0, 15, "direct"), (50.0, 10, "riccati"),
                                (50.0, 10, "direct"), (50.0, 10, "casadi"), (25.0, 10, "riccati")):
            print(f"[bench nmpc] 10 vehicles, {rate:g} Hz, N={nodes}, {qp}, real time ...", flush=True)
            swarm.append(_swarm(rate, nodes, args.base_port, qp))
    lines = ["Machine: " + ", ".join(f"{k} {v}" for k, v in machine().items()), "",
             "| nodes | QP path | neighbours | mode | median (ms) | p99 (ms) | of which QP data + QP, median (ms) "
             "| QP iterations | acados C core / from Python (ms) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['nodes']} | {r['qp_interface']} | {r['neighbours']} | {r['mode']} | {r['median_ms']} | "
                     f"{r['p99_ms']} | {r['qp_median_ms']} | "
                     f"{r['qp_iterations_median']:g} | {ACADOS['c_core_ms']} / {ACADOS['from_python_ms']} (N=15) |")
    if swarm:
        lines += ["", "| 10 vehicles | CPU per vehicle in flight (% of a core) | total "
                  "| missed ticks median / max (%) | fallback ticks | min separation (m) | all reached |",
                  "|---|---|---|---|---|---|---|"]
        for s in swarm:
            lines.append(f"| {s['rate_hz']:g} Hz, N={s['nodes']}, {s['qp_interface']} | "
                         f"{s['cpu_pct_per_vehicle_median']} | "
                         f"{s['cpu_pct_total']} | {s['missed_pct_median']} / {s['missed_pct_max']} | "
                         f"{s['fallback_ticks_total']} | {s['min_separation_m']} | {s['reached_all']} |")
    table = "\n".join(lines)
    out = write_results(args.out, "nmpc", {"step_time": rows, "swarm": swarm, "acados_reference": ACADOS}, table)
    print(table)
    print(f"[bench nmpc] results in {out}/nmpc.json")
    return 0
