"""The planner's local terminal rule (docs/planner.md#the-terminal-rule): a decentralized end game.

The learned planner can leave robots short of the last goals: one stalled a few tenths of a metre from a
goal, or standing idle, on no goal, while a goal its observation does not reach (beyond its five nearest)
stays uncovered. The rule, applied to each round's subgoal with only what the robot knows (the mission's
goals, its own position and its neighbours' beacons), so the swarm stays serverless:

1. **near goal**: a goal within ``radius_m`` that no known robot is nearer to is taken;
2. **idle robot**: a robot the planner leaves standing (its subgoal within ``stall_m`` of it) that covers
   no goal takes the uncovered goal a greedy matching gives it: uncovered goals (no known robot within
   ``coverage_m``) and free robots (known robots within ``coverage_m`` of no goal) paired by increasing
   distance. Robots that know the same positions compute the same matching, so two idle robots do not
   both run for one goal.

Otherwise the planner's subgoal stands. ``radius_m = 0`` turns the rule off: the paper's planner.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# planner.terminal_radius_m and planner.terminal_stall_m defaults, chosen on the point-mass benchmark's
# validation scenarios (docs/planner.md#the-terminal-rule); terminal_radius_m = 0 is the paper's planner
DEFAULT_RADIUS_M = 0.5
DEFAULT_STALL_M = 0.5


def take_near_goal(own_ne_m: np.ndarray, subgoal_ne_m: np.ndarray, peers_ne_m: Mapping[int, np.ndarray],
                   goals_ne_m: np.ndarray, radius_m: float, stall_m: float = DEFAULT_STALL_M,
                   coverage_m: float = 0.2) -> np.ndarray:
    """The subgoal to fly (north-east, m): the rule's goal, else the planner's own ``subgoal_ne_m``."""
    goals = np.asarray(goals_ne_m, dtype=float).reshape(-1, 2)
    if radius_m <= 0 or len(goals) == 0:
        return subgoal_ne_m
    own = np.asarray(own_ne_m, dtype=float)[:2]
    robots = np.vstack([own, *(np.asarray(p, dtype=float)[:2] for p in peers_ne_m.values())])  # row 0: itself
    d = np.linalg.norm(goals[:, None, :] - robots[None], axis=2)  # goal x robot
    near = np.flatnonzero(d[:, 0] <= radius_m)
    for g in near[np.argsort(d[near, 0], kind="stable")]:
        if d[g, 0] <= d[g].min():
            return goals[g].copy()
    if np.linalg.norm(np.asarray(subgoal_ne_m, dtype=float)[:2] - own) >= stall_m or d[:, 0].min() <= coverage_m:
        return subgoal_ne_m
    uncovered = np.flatnonzero(d.min(axis=1) > coverage_m)
    free = np.flatnonzero(d.min(axis=0) > coverage_m)
    if len(uncovered) == 0:
        return subgoal_ne_m
    pairs = sorted((d[g, r], g, r) for g in uncovered for r in free)
    taken_g: set[int] = set()
    taken_r: set[int] = set()
    for _, g, r in pairs:
        if g in taken_g or r in taken_r:
            continue
        if r == 0:
            return goals[g].copy()
        taken_g.add(g)
        taken_r.add(r)
    return subgoal_ne_m


def swarm_terminal(pos_ne_m: np.ndarray, subgoals_ne_m: np.ndarray, goals_ne_m: np.ndarray, radius_m: float,
                   stall_m: float = DEFAULT_STALL_M, coverage_m: float = 0.2) -> np.ndarray:
    """``take_near_goal`` for every robot of a swarm that all know each other (the point-mass benchmark; on a
    20 m field every daemon hears every beacon)."""
    if radius_m <= 0:
        return subgoals_ne_m
    out = np.array(subgoals_ne_m, dtype=float, copy=True)
    for i in range(len(pos_ne_m)):
        peers = {j: pos_ne_m[j] for j in range(len(pos_ne_m)) if j != i}
        out[i] = take_near_goal(pos_ne_m[i], subgoals_ne_m[i], peers, goals_ne_m, radius_m, stall_m, coverage_m)
    return out


__all__ = ["DEFAULT_RADIUS_M", "DEFAULT_STALL_M", "take_near_goal", "swarm_terminal"]
