"""Observations and the M-nearest communication graph from raw positions, in torch.

Batched over graphs, differentiable where it matters, exportable to ONNX (top-k). The
training loop and the exported swarm graph both use it; it is written independently of
``agent.observation`` (numpy), and the tests check the two agree.
"""

from __future__ import annotations

import torch


def _nearest(rel: torch.Tensor, d2: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """k nearest by d2 (B, N, C) with +inf for excluded entries; padded when C < k."""
    b, n = d2.shape[0], d2.shape[1]
    d2p = torch.cat([d2, torch.full((b, n, k), float("inf"), dtype=d2.dtype)], dim=2)
    relp = torch.cat([rel, torch.zeros(b, n, k, 2, dtype=rel.dtype)], dim=2)
    dist, idx = torch.topk(d2p, k, dim=2, largest=False, sorted=True)
    mask = torch.isfinite(dist).to(rel.dtype)
    sel = torch.gather(relp, 2, idx[..., None].expand(b, n, k, 2)) * mask[..., None]
    return sel, mask, idx


def graph_inputs(robots: torch.Tensor, goals: torch.Tensor, *, world_m: float, n_goals: int, n_robots: int,
                 neighbours: int, goal_valid: torch.Tensor | None = None,
                 robot_valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """robots (B, N, 2), goals (B, G, 2) -> obs (B, N, D), neighbour idx (B, N, M), mask (B, N, M).

    ``goal_valid`` (B, N, G) hides goals from individual robots (training dropout, padding);
    ``robot_valid`` (B, N) marks padding robots, which nobody sees or talks to.
    """
    b, n = robots.shape[0], robots.shape[1]
    scale = 2.0 * world_m
    g_rel = (goals[:, None, :, :] - robots[:, :, None, :]) / scale
    g_d2 = (g_rel ** 2).sum(-1)
    if goal_valid is not None:
        g_d2 = torch.where(goal_valid, g_d2, torch.full_like(g_d2, float("inf")))
    g_sel, g_mask, _ = _nearest(g_rel, g_d2, n_goals)
    r_rel = (robots[:, None, :, :] - robots[:, :, None, :]) / scale
    hidden = (torch.eye(n, dtype=robots.dtype) > 0.5)[None].expand(b, n, n)
    if robot_valid is not None:
        hidden = hidden | ~robot_valid[:, None, :]
    r_d2 = torch.where(hidden, torch.full_like(r_rel[..., 0], float("inf")), (r_rel ** 2).sum(-1))
    r_sel, r_mask, _ = _nearest(r_rel, r_d2, n_robots)
    _, nb_mask, nb_idx = _nearest(r_rel, r_d2, neighbours)
    nb_idx = torch.where(nb_mask > 0.5, nb_idx, torch.zeros_like(nb_idx))  # padding slots are masked
    obs = torch.cat([robots / world_m, g_sel.reshape(b, n, -1), g_mask, r_sel.reshape(b, n, -1), r_mask], dim=2)
    return obs, nb_idx, nb_mask


def flatten_graphs(obs: torch.Tensor, idx: torch.Tensor, mask: torch.Tensor):
    """(B, N, ...) graphs to one disconnected graph of B*N nodes for Planner.forward_graph."""
    b, n = obs.shape[0], obs.shape[1]
    offset = (torch.arange(b) * n)[:, None, None]
    return obs.reshape(b * n, -1), (idx + offset).reshape(b * n, -1), mask.reshape(b * n, -1)
