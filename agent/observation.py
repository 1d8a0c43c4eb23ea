"""Planner observations and the communication graph (docs/design.md §5), sans-I/O.

o_i = [p_i / D_w,
       (g_j - p_i) / (2 D_w) for the P_g nearest goals,   then their P_g mask bits,
       (p_k - p_i) / (2 D_w) for the P_r nearest robots,  then their P_r mask bits]
nearest first; missing entries are zeros with mask bit 0. Planning is 2-D (north, east)
in the swarm frame; the planning area is [0, D_w]^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class ObservationError(ValueError):
    pass


@dataclass(frozen=True)
class ObservationSpec:
    world_m: float = 20.0
    n_goals: int = 5  # P_g
    n_robots: int = 3  # P_r
    n_neighbours: int = 2  # M

    @property
    def dim(self) -> int:
        return 2 + 3 * self.n_goals + 3 * self.n_robots


def _nearest_rel(own: np.ndarray, others: np.ndarray, k: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    rel = np.zeros((k, 2))
    mask = np.zeros(k)
    if len(others):
        d = others - own
        order = np.argsort(np.einsum("ij,ij->i", d, d), kind="stable")[:k]
        rel[: len(order)] = d[order] / scale
        mask[: len(order)] = 1.0
    return rel, mask


def build_observation(spec: ObservationSpec, own_ne_m, goals_ne_m, others_ne_m) -> np.ndarray:
    """One robot's observation from its position, the goals and the other robots' positions."""
    own = np.asarray(own_ne_m, dtype=float).reshape(-1)
    goals = np.asarray(goals_ne_m, dtype=float).reshape(-1, 2)
    others = np.asarray(others_ne_m, dtype=float).reshape(-1, 2)
    if own.shape != (2,):
        raise ObservationError(f"own position must be (north, east), got shape {own.shape}")
    for name, arr in (("own position", own), ("goals", goals), ("robots", others)):
        if not np.all(np.isfinite(arr)):
            raise ObservationError(f"non-finite value in {name}")
    scale = 2.0 * spec.world_m
    g_rel, g_mask = _nearest_rel(own, goals, spec.n_goals, scale)
    r_rel, r_mask = _nearest_rel(own, others, spec.n_robots, scale)
    return np.concatenate([own / spec.world_m, g_rel.ravel(), g_mask, r_rel.ravel(), r_mask])


def build_observations(spec: ObservationSpec, robots_ne_m: np.ndarray, goals_ne_m: np.ndarray) -> np.ndarray:
    """Every robot's observation (N, dim), each seeing all other robots."""
    robots = np.asarray(robots_ne_m, dtype=float)
    return np.stack([build_observation(spec, robots[i], goals_ne_m, np.delete(robots, i, axis=0))
                     for i in range(len(robots))])


def neighbour_graph(robots_ne_m: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """N_i = the m nearest *other* robots (ties by id): indices (N, m) and mask (N, m)."""
    p = np.asarray(robots_ne_m, dtype=float)
    n = len(p)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)
    np.fill_diagonal(d2, np.inf)
    order = np.argsort(d2, axis=1, kind="stable")[:, :m]
    idx = np.zeros((n, m), dtype=np.int64)
    mask = np.zeros((n, m))
    k = min(m, n - 1)
    idx[:, :k] = order[:, :k]
    mask[:, :k] = 1.0
    return idx, mask


def subgoal_from_output(own_ne_m, s_tilde, spatial_horizon_m: float) -> np.ndarray:
    """s = p + S_p * s~ * min(1, 1 / ||s~||) (docs/design.md §5), for any S_p at test time."""
    s = np.asarray(s_tilde, dtype=float)
    n = np.linalg.norm(s, axis=-1, keepdims=True)
    return np.asarray(own_ne_m, dtype=float) + spatial_horizon_m * s * np.minimum(1.0, 1.0 / np.maximum(n, 1e-12))
