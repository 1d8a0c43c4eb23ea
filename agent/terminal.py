"""The planner's local terminal rule (docs/planner.md#the-terminal-rule): a decentralized end game.

The learned planner can leave a robot short of a goal at the end of a mission (robots stalled 0.2-2.4 m
short in the full stack). The rule, applied to each round's subgoal: when a goal lies within ``radius_m``
of the robot and no robot it knows of (its neighbours' beacons) is nearer to that goal, the robot takes
the goal itself. Only what the robot's neighbourhood knows enters, so the swarm stays serverless; the
nearest goal not claimed by a nearer neighbour wins. ``radius_m = 0`` is the paper's planner, unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# planner.terminal_radius_m's default (0: off, the paper's planner); chosen on validation scenarios
# (docs/planner.md#the-terminal-rule)
DEFAULT_RADIUS_M = 0.0


def take_near_goal(own_ne_m: np.ndarray, subgoal_ne_m: np.ndarray, peers_ne_m: Mapping[int, np.ndarray],
                   goals_ne_m: np.ndarray, radius_m: float) -> np.ndarray:
    """The subgoal to fly: the nearest goal within ``radius_m`` that no known peer is nearer to, else the
    planner's own ``subgoal_ne_m``. All north-east, metres."""
    goals = np.asarray(goals_ne_m, dtype=float).reshape(-1, 2)
    if radius_m <= 0 or len(goals) == 0:
        return subgoal_ne_m
    own = np.asarray(own_ne_m, dtype=float)[:2]
    d_own = np.linalg.norm(goals - own, axis=1)
    near = np.flatnonzero(d_own <= radius_m)
    if len(near) == 0:
        return subgoal_ne_m
    peers = np.array([np.asarray(p, dtype=float)[:2] for p in peers_ne_m.values()]).reshape(-1, 2)
    for g in near[np.argsort(d_own[near])]:
        if len(peers) == 0 or not np.any(np.linalg.norm(peers - goals[g], axis=1) < d_own[g]):
            return goals[g].copy()
    return subgoal_ne_m


def swarm_terminal(pos_ne_m: np.ndarray, subgoals_ne_m: np.ndarray, goals_ne_m: np.ndarray,
                   radius_m: float) -> np.ndarray:
    """``take_near_goal`` for every robot of a swarm that all know each other (the point-mass benchmark; on a
    20 m field every daemon hears every beacon)."""
    if radius_m <= 0:
        return subgoals_ne_m
    out = np.array(subgoals_ne_m, dtype=float, copy=True)
    for i in range(len(pos_ne_m)):
        peers = {j: pos_ne_m[j] for j in range(len(pos_ne_m)) if j != i}
        out[i] = take_near_goal(pos_ne_m[i], out[i], peers, goals_ne_m, radius_m)
    return out


__all__ = ["DEFAULT_RADIUS_M", "take_near_goal", "swarm_terminal"]
