"""Virtual-time antipodal swaps: separation, saturation and failed QPs per seed, for comparing controls.

``python -m bench.swap_sweep --qp riccati --vehicles 10 --seeds 1,2,3 [--rate 100 --nodes 15]``
flies the built-in simulator and N flight sessions on one virtual clock
(:class:`stress.flight_lockstep.LoopbackFlight`, realism on): take-off to 2 m, every vehicle to
the antipodal point of a 4 m circle, 15 s. One JSON line per seed: ground-truth minimum
separation (every physics step), the largest motor-saturation fraction, failed QPs by status,
vehicles no longer flying (the failure ladder landed them) and the largest distance to goal at
the end. Deterministic for a seed unless a solve overruns its tick in wall time (the controller's
overrun check reads real solve times; overruns are counted). The docs' sweep tables
(docs/flight.md) come from this.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import numpy as np

PORTS = {"bind_base_port": 33000, "send_base_port": 33050, "feed.base_port": 33100}


def fly(qp: str, vehicles: int, seed: int, rate_hz: float, nodes: int, duration_s: float = 15.0) -> dict:
    from bench.flight_swarm import antipodal
    from flight.controller import ControllerConfig
    from flight.nmpc import NmpcConfig
    from flight.vehicle import Phase
    from sim.config import load_sim_config
    from stress.flight_lockstep import LoopbackFlight

    swap = antipodal(vehicles)
    cfg = load_sim_config(vehicles=vehicles, spawn_ne_m=swap.spawn_ne_m, **PORTS,
                          **{"realism.enabled": True, "realism.seed": seed})
    ctrl = ControllerConfig(rate_hz=rate_hz, nmpc=NmpcConfig(nodes=nodes, qp_interface=qp))
    t0 = time.monotonic()
    h = LoopbackFlight(cfg, ctrl, tick_hz=rate_hz)
    if not h.takeoff(2.0):
        raise RuntimeError("take-off did not complete")
    goals = [np.array([g[0], g[1], -2.0]) for g in swap.goals_ne_m]
    h.goto(goals)
    h.run_for(duration_s)
    summary = h.world.summary()
    pos = h.world.physics.state.pos_ned_m
    by_status = Counter()
    for s in h.sessions:
        by_status.update(s.ctrl.failed_by_status)
    return {"qp_interface": qp, "vehicles": vehicles, "seed": seed, "rate_hz": rate_hz, "nodes": nodes,
            "min_separation_m": round(summary["separation"]["min_distance_m"], 3),
            "violation_steps": summary["separation"]["violation_steps"],
            "motor_saturation_max": max(summary["motor_saturation_fraction"]),
            "failed_qps": sum(by_status.values()), "failed_by_status": dict(by_status),
            "overruns": sum(s.ctrl.stats["overruns"] for s in h.sessions),
            "not_flying": sum(s.phase is not Phase.FLYING for s in h.sessions),
            "goal_error_max_m": round(max(float(np.linalg.norm(pos[i] - goals[i])) for i in range(vehicles)), 3),
            "wall_s": round(time.monotonic() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    from flight import DEFAULT_QP_INTERFACE, QP_INTERFACES

    p = argparse.ArgumentParser(prog="python -m bench.swap_sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--qp", default=DEFAULT_QP_INTERFACE, choices=QP_INTERFACES)
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--seeds", default="1,2,3", help="realism seeds, comma separated")
    p.add_argument("--rate", type=float, default=100.0, help="control rate, Hz")
    p.add_argument("--nodes", type=int, default=15, help="NMPC shooting nodes")
    args = p.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        p.error(f"--seeds must be integers separated by commas, not {args.seeds!r}")
    if not 2 <= args.vehicles <= 20:
        p.error("--vehicles must be in [2, 20]")
    for seed in seeds:
        print(json.dumps(fly(args.qp, args.vehicles, seed, args.rate, args.nodes)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
