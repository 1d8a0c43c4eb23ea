"""How long the daemon's computation takes, in the lockstep harness's simulated time.

A profile is the distribution of one control tick's duration (start to setpoint sent, for ticks flown by a
fresh NMPC solve) measured in live daemons: ``swarmd launch`` writes each agent's quantiles
(``ticks.solved_tick_ms_quantiles`` in ``agent<i>.json``), and

    swarmd stress --fit-compute runs/<launch run> --name live-2core

averages them over the agents (quantile by quantile) into ``stress/compute/<name>.json``. The harness
draws every solve's duration from it (inverse CDF, linear between the stored quantiles, seeded per drone):
a draw longer than the control period is an overrun, which the failure ladder handles as it does live, and
the setpoint reaches the vehicle that much later. ``compute = "zero"`` (instant) is for debugging only.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PROFILE_DIR = Path(__file__).resolve().parent / "compute"


@dataclass(frozen=True)
class ComputeProfile:
    name: str
    source: str  # the launch run it was fitted from, machine and date
    pct: tuple[float, ...]  # percentiles, ascending, within (0, 100)
    tick_ms: tuple[float, ...]  # the solved tick's duration at each percentile

    def __post_init__(self) -> None:
        if len(self.pct) < 2 or len(self.pct) != len(self.tick_ms):
            raise ValueError("a compute profile needs matching percentiles and durations (at least two)")
        if list(self.pct) != sorted(self.pct) or list(self.tick_ms) != sorted(self.tick_ms):
            raise ValueError("a compute profile's percentiles and durations must ascend")
        if not all(math.isfinite(v) and v >= 0 for v in self.tick_ms):
            raise ValueError("a compute profile's durations must be finite and >= 0")

    def draw_s(self, rng: np.random.Generator) -> float:
        """One solved tick's duration: inverse CDF, flat beyond the outermost stored quantiles."""
        u = 100.0 * rng.random()
        return 1e-3 * float(np.interp(u, self.pct, self.tick_ms))

    def as_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "pct": list(self.pct), "tick_ms": list(self.tick_ms)}


def shipped_profiles() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.json"))


def load_profile(name: str) -> ComputeProfile:
    p = PROFILE_DIR / f"{name}.json"
    if not p.exists():
        raise ValueError(f"no compute profile {name!r} (shipped: {', '.join(shipped_profiles()) or 'none'}, "
                         "or 'zero')")
    d = json.loads(p.read_text())
    return ComputeProfile(d["name"], d["source"], tuple(d["pct"]), tuple(d["tick_ms"]))


def fit_from_launch(run_dir: Path, name: str) -> ComputeProfile:
    """Average the agents' solved-tick quantiles of a ``swarmd launch`` run folder."""
    from swarm.launch import agent_reports

    curves = []
    for r in agent_reports(Path(run_dir)).values():
        try:
            q = r["ticks"]["solved_tick_ms_quantiles"]
        except (KeyError, TypeError):
            continue
        if q:
            curves.append({float(k): float(v) for k, v in q.items()})
    if not curves:
        raise ValueError(f"{run_dir}: no agent report with ticks.solved_tick_ms_quantiles (a swarmd launch run "
                         "folder from this version)")
    pct = sorted(set.intersection(*(set(c) for c in curves)))
    tick = [float(np.mean([c[p] for c in curves])) for p in pct]
    summary = Path(run_dir) / "summary.json"
    machine = json.loads(summary.read_text()).get("machine", "") if summary.exists() else ""
    src = f"swarmd launch run {Path(run_dir).name}, {len(curves)} agents, {machine}, {time.strftime('%Y-%m-%d')}"
    return ComputeProfile(name, src, tuple(pct), tuple(round(float(v), 3) for v in np.maximum.accumulate(tick)))


def save_profile(p: ComputeProfile) -> Path:
    PROFILE_DIR.mkdir(exist_ok=True)
    out = PROFILE_DIR / f"{p.name}.json"
    out.write_text(json.dumps(p.as_dict(), indent=1) + "\n")
    return out
