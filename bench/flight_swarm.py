"""Real-time fixed-goal flights: the built-in simulator plus one ``swarmd fly`` process per vehicle.

No planner: every vehicle flies to a given goal with its own ECBF-NMPC, neighbours from
the simulator's ground-truth feed. Used by the flight acceptance tests and by
``swarmd bench nmpc`` for the CPU-per-vehicle figure. Each process runs in its own
process session; all of them are killed if the harness is interrupted.
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flight import DEFAULT_QP_INTERFACE
from sim.config import load_sim_config
from sim.server import SimThread


@dataclass(frozen=True)
class SwarmFlight:
    spawn_ne_m: tuple[tuple[float, float], ...]
    goals_ne_m: tuple[tuple[float, float], ...]
    alt_m: float = 2.0
    realism: bool = True
    feed_age_s: float = 0.0
    hold_s: float = 2.0  # hold at the goal this long, then land
    timeout_s: float = 60.0
    output: str | None = None
    wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = 100.0
    nodes: int | None = None
    qp_interface: str = DEFAULT_QP_INTERFACE
    profile_ticks: bool = False  # swarmd fly --profile-ticks: each report's tick_profile


def antipodal(n: int, radius_m: float = 4.0, center_ne_m=(5.0, 5.0)) -> SwarmFlight:
    pts = tuple((center_ne_m[0] + radius_m * math.cos(2 * math.pi * k / n),
                 center_ne_m[1] + radius_m * math.sin(2 * math.pi * k / n)) for k in range(n))
    if n == 2:
        pts = ((center_ne_m[0] - radius_m, center_ne_m[1]), (center_ne_m[0] + radius_m, center_ne_m[1]))
    goals = tuple(pts[(k + n // 2) % n] for k in range(n))
    return SwarmFlight(pts, goals)


def fly_swarm(flight: SwarmFlight, ports: dict, out_dir: Path, *, sample_hz: float = 100.0) -> dict:
    """Fly the scenario; returns the simulator summary, each vehicle's report and sampled ground truth."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n = len(flight.spawn_ne_m)
    from flight.nmpc import NmpcConfig, prebuild

    # once here, not in ten starting processes waiting on the builder's lock
    prebuild(NmpcConfig(nodes=flight.nodes or NmpcConfig.nodes, qp_interface=flight.qp_interface))
    cfg = load_sim_config(vehicles=n, spawn_ne_m=flight.spawn_ne_m, **ports,
                          **{"realism.enabled": flight.realism, "feed.added_age_s": flight.feed_age_s,
                             "realism.wind_mean_ned_mps": flight.wind_ned_mps})
    # the simulator is a thread of this process: a full collection over a long test session's heap would
    # stall its telemetry past the daemons' stale limit, so the objects that exist now are left out of it
    gc.collect()
    gc.freeze()
    sim = SimThread(cfg, log_dir=out_dir / "sim").start()
    procs = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    try:
        for i in range(n):
            args = [sys.executable, "-m", "flight.cli", "--connect", f"udpin://{cfg.host}:{cfg.send_base_port + i}",
                    "--sysid", str(i + 1), "--origin", f"{flight.spawn_ne_m[i][0]},{flight.spawn_ne_m[i][1]},0",
                    "--goto", f"{flight.goals_ne_m[i][0]},{flight.goals_ne_m[i][1]},{flight.alt_m}",
                    "--feed-port", str(cfg.feed.base_port + i), "--land-after", str(flight.hold_s),
                    "--timeout", str(flight.timeout_s), "--rate-hz", str(flight.rate_hz),
                    "--summary", str(out_dir / f"vehicle{i}.json"), "--quiet", "--set-px4-params", "swarm"]
            if flight.output:
                args += ["--output", flight.output]
            if flight.nodes:
                args += ["--nodes", str(flight.nodes)]
            args += ["--qp-interface", flight.qp_interface]
            if flight.profile_ticks:
                args += ["--profile-ticks"]
            log = open(out_dir / f"vehicle{i}.log", "w")
            procs.append(subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True))
        t_end = time.monotonic() + flight.timeout_s + 40.0
        truth_t, truth_p = [], []
        next_sample = time.monotonic()
        while time.monotonic() < t_end and any(p.poll() is None for p in procs):
            now = time.monotonic()
            if now >= next_sample:
                truth, _ = sim.snapshot()
                truth_t.append(now)
                truth_p.append(truth.pos_ned_m.copy())
                next_sample += 1.0 / sample_hz
            time.sleep(max(0.0, min(0.05, next_sample - time.monotonic())))
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        summary = sim.stop()
        gc.unfreeze()
    reports = []
    for i in range(n):
        f = out_dir / f"vehicle{i}.json"
        reports.append(json.loads(f.read_text()) if f.exists() else None)
    return {"sim": summary, "vehicles": reports, "returncodes": [p.returncode for p in procs],
            "truth_t": np.array(truth_t), "truth_pos": np.array(truth_p)}
