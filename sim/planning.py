"""Point-mass planning environment, Hungarian expert and greedy baseline (sans-I/O).

The benchmark dynamics of docs/design.md §6: point robots in the D_w x D_w planning area
(north, east), each dt every robot moves at most v_max dt toward its current subgoal;
subgoals are held between planner ticks (2 Hz, the first at t = 0). Training uses the
coarser p(t+1) = s(t) step of §5 (one step = T_p) through the same expert.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from agent.planner import clamp_norm, hungarian_targets  # one assignment rule for expert and daemon


@dataclass(frozen=True)
class PlanningParams:
    world_m: float = 20.0  # D_w
    d_safe_m: float = 0.5
    v_max_mps: float = 2.0
    dt_s: float = 0.1
    plan_hz: float = 2.0
    coverage_m: float = 0.2  # c
    spatial_horizon_m: float = 4.0  # S_p

    def __post_init__(self) -> None:
        if min(self.world_m, self.v_max_mps, self.dt_s, self.plan_hz, self.coverage_m, self.spatial_horizon_m) <= 0:
            raise ValueError("planning parameters must be positive")


def _spread_points(n: int, rng: np.random.Generator, world_m: float, min_dist_m: float) -> np.ndarray:
    """n uniform points in the square, pairwise at least min_dist_m apart (rejection sampling)."""
    if n * (min_dist_m ** 2) > 0.5 * world_m ** 2:
        raise ValueError(f"cannot place {n} points {min_dist_m} m apart in a {world_m} m square")
    pts = np.empty((0, 2))
    while len(pts) < n:
        cand = rng.uniform(0.0, world_m, size=(2 * (n - len(pts)) + 4, 2))
        for c in cand:
            if len(pts) == n:
                break
            if len(pts) == 0 or np.min(np.sum((pts - c) ** 2, axis=1)) >= min_dist_m ** 2:
                pts = np.vstack([pts, c])
    return pts


def random_scenario(n_robots: int, rng: np.random.Generator, params: PlanningParams = PlanningParams(),
                    n_goals: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Starts (n, 2) and goals (m, 2), uniform, each set at least d_safe apart."""
    starts = _spread_points(n_robots, rng, params.world_m, params.d_safe_m)
    goals = _spread_points(n_robots if n_goals is None else n_goals, rng, params.world_m, params.d_safe_m)
    return starts, goals


def expert_subgoals(pos: np.ndarray, goals: np.ndarray, spatial_horizon_m: float) -> np.ndarray:
    """Hungarian expert, recomputed from the current positions (docs/design.md §5)."""
    return pos + clamp_norm(hungarian_targets(pos, goals) - pos, spatial_horizon_m)


def greedy_subgoals(pos: np.ndarray, goals: np.ndarray, spatial_horizon_m: float) -> np.ndarray:
    """Nearest-goal baseline: every robot heads for its closest goal, conflicts ignored."""
    nearest = goals[np.argmin(cdist(pos, goals), axis=1)]
    return pos + clamp_norm(nearest - pos, spatial_horizon_m)


def move_toward(pos: np.ndarray, subgoal: np.ndarray, step_m: float) -> np.ndarray:
    """p += min(v_max dt, ||s - p||) (s - p) / ||s - p||."""
    d = subgoal - pos
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    return pos + d * (np.minimum(step_m, dist) / np.maximum(dist, 1e-12))


def covered_fraction(pos: np.ndarray, goals: np.ndarray, coverage_m: float) -> float:
    """Goals with some robot within c, at this instant."""
    return float(np.mean(np.min(cdist(goals, pos), axis=1) < coverage_m))


def rollout_coverage(policy, starts: np.ndarray, goals: np.ndarray, t_final_s: list[float],
                     params: PlanningParams = PlanningParams()) -> list[float]:
    """Coverage at each T_f (docs/design.md §6). ``policy(pos, goals) -> subgoals`` (n, 2)."""
    steps_per_plan = int(round(1.0 / (params.plan_hz * params.dt_s)))
    want = {int(round(t / params.dt_s)): t for t in t_final_s}
    last = max(want)
    pos = starts.copy()
    sub = pos
    out: dict[float, float] = {}
    for k in range(last + 1):
        if k in want:
            out[want[k]] = covered_fraction(pos, goals, params.coverage_m)
        if k == last:
            break
        if k % steps_per_plan == 0:
            sub = policy(pos, goals)
        pos = move_toward(pos, sub, params.v_max_mps * params.dt_s)
    return [out[t] for t in t_final_s]


def time_to_cover_all(policy, starts: np.ndarray, goals: np.ndarray, params: PlanningParams = PlanningParams(),
                      t_max_s: float = 60.0) -> float | None:
    """The first instant every goal has a robot within c at once (docs/design.md §6's coverage time) under the
    planning benchmark's point-mass dynamics, or None within ``t_max_s``: the planner alone, no flight stack."""
    steps_per_plan = int(round(1.0 / (params.plan_hz * params.dt_s)))
    pos = starts.copy()
    sub = pos
    for k in range(int(round(t_max_s / params.dt_s)) + 1):
        if covered_fraction(pos, goals, params.coverage_m) == 1.0:
            return round(k * params.dt_s, 3)
        if k % steps_per_plan == 0:
            sub = policy(pos, goals)
        pos = move_toward(pos, sub, params.v_max_mps * params.dt_s)
    return None


def evaluation_seed(n_robots: int, index: int) -> int:
    """Evaluation (test) scenarios use seeds disjoint from training (training seeds are < 2**31)."""
    return 2 ** 31 + 1000 * n_robots + index


def validation_seed(n_robots: int, index: int) -> int:
    """Validation scenarios, for choosing a planner's settings: disjoint from training and from the test
    scenarios of ``evaluation_seed`` (which stay below 2**31 + 10**6 for up to 999 robots)."""
    return 2 ** 31 + 10 ** 6 + 1000 * n_robots + index


__all__ = ["PlanningParams", "random_scenario", "expert_subgoals", "greedy_subgoals", "rollout_coverage",
           "hungarian_targets", "move_toward", "covered_fraction", "clamp_norm", "evaluation_seed", "validation_seed",
           "time_to_cover_all"]
