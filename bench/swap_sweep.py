"""Virtual-time antipodal swaps: separation, saturation and failed QPs per seed, for comparing controls.

``python -m bench.swap_sweep --qp riccati --vehicles 10 --seeds 1,2,3 [--rate 100 --nodes 15]``
flies the built-in simulator and N flight sessions on one virtual clock
(:class:`stress.flight_lockstep.LoopbackFlight`, realism on): take-off to 2 m, every vehicle to
the antipodal point of a 4 m circle, 15 s. One JSON line per seed: ground-truth minimum
separation (every physics step), the largest true speed (the ECBF design assumes v_max), the
largest motor-saturation fraction, failed QPs by status, ticks the sink limiter raised, vehicles
no longer flying (the failure ladder landed them) and the largest distance to goal at the end.

``--neighbour-age`` and ``--goto-jitter`` bring it closer to the real-time test
(``tests/flight/test_fly_realtime.py``): there the simulator's ground-truth feed runs at 20 Hz, so a
neighbour state is 0-50 ms old, and each daemon is sent on its way when its own take-off ends.

Deterministic for a seed unless a solve overruns its tick in wall time (the controller's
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


def fly(qp: str, vehicles: int, seed: int, rate_hz: float, nodes: int, duration_s: float = 15.0, *,
        neighbour_age_s: float = 0.0, goto_jitter_s: float = 0.0) -> dict:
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
    h = LoopbackFlight(cfg, ctrl, tick_hz=rate_hz, neighbour_age_s=neighbour_age_s)
    if not h.takeoff(2.0):
        raise RuntimeError("take-off did not complete")
    goals = [np.array([g[0], g[1], -2.0]) for g in swap.goals_ne_m]
    leave_s = h.now_s + np.random.default_rng(seed).uniform(0.0, goto_jitter_s, vehicles)
    sent = np.zeros(vehicles, dtype=bool)
    speed_max = 0.0
    end = h.now_s + duration_s
    while h.now_s < end:
        for i in np.flatnonzero(~sent & (h.now_s >= leave_s)):
            h.sessions[i].goto(h.now_s, goals[i])
            sent[i] = True
        h.step()
        speed_max = max(speed_max, float(np.max(np.linalg.norm(h.world.truth.vel_ned_mps, axis=1))))
    summary = h.world.summary()
    pos = h.world.physics.state.pos_ned_m
    by_status = Counter()
    for s in h.sessions:
        by_status.update(s.ctrl.failed_by_status)
    return {"qp_interface": qp, "vehicles": vehicles, "seed": seed, "rate_hz": rate_hz, "nodes": nodes,
            "min_separation_m": round(summary["separation"]["min_distance_m"], 3),
            "violation_steps": summary["separation"]["violation_steps"],
            "speed_max_mps": round(speed_max, 2), "neighbour_age_s": neighbour_age_s, "goto_jitter_s": goto_jitter_s,
            "motor_saturation_max": max(summary["motor_saturation_fraction"]),
            "failed_qps": sum(by_status.values()), "failed_by_status": dict(by_status),
            "overruns": sum(s.ctrl.stats["overruns"] for s in h.sessions),
            # ticks whose setpoint the sink limiter had to raise (the plan keeps to its envelope: rare)
            "sink_limited": sum(s.ctrl.stats["sink_limited"] for s in h.sessions),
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
    p.add_argument("--neighbour-age", type=float, default=0.0, help="age of every neighbour state, s (the feed's)")
    p.add_argument("--goto-jitter", type=float, default=0.0,
                   help="each vehicle leaves up to this long after the first (drawn per seed), s")
    args = p.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        p.error(f"--seeds must be integers separated by commas, not {args.seeds!r}")
    if not 2 <= args.vehicles <= 20:
        p.error("--vehicles must be in [2, 20]")
    if not 0.0 <= args.neighbour_age <= 1.0:
        p.error("--neighbour-age must be in [0, 1] s")
    if not 0.0 <= args.goto_jitter <= 5.0:
        p.error("--goto-jitter must be in [0, 5] s")
    for seed in seeds:
        print(json.dumps(fly(args.qp, args.vehicles, seed, args.rate, args.nodes, neighbour_age_s=args.neighbour_age,
                             goto_jitter_s=args.goto_jitter)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
