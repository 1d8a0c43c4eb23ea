"""``swarmd bench sim-step``: the simulated PX4 inner loops' step responses.

A 20 degree roll step (attitude + thrust setpoints) and a 1 rad/s roll-rate step (body
rates, bypassing the attitude loop), flown on the simulator core with realism off,
starting from hover at 50 m. Reports 90 % rise time, 5 % settling time and overshoot.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from flight import quaternion as quat
from sim.commander import NavState
from sim.config import load_sim_config
from sim.world import SimWorld


def step_response(mode: str, magnitude: float, duration_s: float = 2.0, engine: str = "casadi"):
    """Returns (t_s, response) for mode 'attitude' (roll, rad) or 'rate' (roll rate, rad/s)."""
    cfg = load_sim_config(vehicles=1, engine=engine, **{"realism.enabled": False})
    w = SimWorld(cfg)
    s = w.physics.state
    s.pos_ned_m[0] = [0.0, 0.0, -50.0]
    s.on_ground[:] = False
    s.motor_norm[:] = w.airframe.hover_thrust_norm
    c = w.commanders[0]
    c.on_setpoint(0.0)
    c.set_mode(0.0, NavState.OFFBOARD)
    c.arm(0.0, force=True)
    h = w.airframe.hover_thrust_norm
    tick = 1.0 / cfg.control_hz
    ts, ys = [], []
    for k in range(1, int(duration_s / tick) + 1):
        t = k * tick
        if mode == "attitude":
            w.set_offboard_setpoint(0, t, quat.from_euler(magnitude, 0.0, 0.0), None, h / math.cos(magnitude))
        else:
            w.set_offboard_setpoint(0, t, None, np.array([magnitude, 0.0, 0.0]), h)
        w.advance(t)
        ts.append(w.now_s)
        ys.append(quat.to_euler(s.q_nb[0])[0] if mode == "attitude" else s.rate_frd_radps[0, 0])
    return np.array(ts), np.array(ys)


def step_metrics(t: np.ndarray, y: np.ndarray, target: float) -> dict:
    overshoot = max(0.0, (float(y.max()) - target) / target)
    outside = np.nonzero(np.abs(y - target) > 0.05 * abs(target))[0]
    settling = float(t[outside[-1]]) if len(outside) else 0.0
    rise = float(t[np.argmax(y >= 0.9 * target)])
    return {"rise_90_s": round(rise, 3), "settling_5pct_s": round(settling, 3), "overshoot": round(overshoot, 3)}


def main(argv: list[str]) -> int:
    from bench.cli import write_results

    p = argparse.ArgumentParser(prog="swarmd bench sim-step", description=__doc__)
    p.add_argument("--out", default="bench_results")
    args = p.parse_args(argv)
    rows = {
        "attitude_roll_20deg": step_metrics(*step_response("attitude", math.radians(20)), math.radians(20)),
        "rate_roll_1radps": step_metrics(*step_response("rate", 1.0), 1.0),
    }
    lines = ["| step | rise to 90 % (s) | settling to 5 % (s) | overshoot |", "|---|---|---|---|"]
    for name, m in rows.items():
        lines.append(f"| {name} | {m['rise_90_s']} | {m['settling_5pct_s']} | {100 * m['overshoot']:.1f} % |")
    table = "\n".join(lines)
    out = write_results(args.out, "sim_step", {"rows": rows}, table)
    print(table)
    print(f"[bench sim-step] results in {out}/sim_step.json and sim_step.md")
    return 0
