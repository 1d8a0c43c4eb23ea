"""ONNX export for decentralized inference, and the model bundle.

Graphs: ``encoder`` (obs (1, D) -> h0 (1, F)); ``layer{l}`` (h0 (1, F), h (1, F),
h_nbrs (M, F), mask (M,) -> h' (1, F)); ``decoder`` (h (1, F) -> s~ (1, 2)); and
``swarm``, the whole swarm in one graph for centralized evaluation: it takes raw robot
and goal positions, builds observations and the M-nearest graph itself (top-k in the
graph, independent of agent.observation), and returns every robot's s~ (N, 2).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import nn

from learn.graph import graph_inputs
from learn.models import ModelSpec, Planner

BUNDLE_FORMAT = 1
OPSET = 17


class SwarmGraph(nn.Module):
    def __init__(self, planner: Planner, world_m: float, n_goals: int, n_robots: int) -> None:
        super().__init__()
        self.planner = planner
        self.world_m = world_m
        self.n_goals = n_goals
        self.n_robots = n_robots

    def forward(self, robots: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        obs, idx, mask = graph_inputs(robots[None], goals[None], world_m=self.world_m, n_goals=self.n_goals,
                                      n_robots=self.n_robots, neighbours=self.planner.spec.neighbours)
        return self.planner.forward_graph(obs[0], idx[0], mask[0])


class _Encoder(nn.Module):
    def __init__(self, p: Planner) -> None:
        super().__init__()
        self.p = p

    def forward(self, obs):
        return self.p.encode(obs)


class _Layer(nn.Module):
    def __init__(self, p: Planner, l: int) -> None:
        super().__init__()
        self.p, self.l = p, l

    def forward(self, h0, h, h_nbrs, mask):
        return self.p.layer(self.l, h0, h, h_nbrs[None], mask[None])


class _Decoder(nn.Module):
    def __init__(self, p: Planner) -> None:
        super().__init__()
        self.p = p

    def forward(self, h):
        return self.p.decode(h)


def _export(module: nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str],
            dynamic: dict | None = None) -> None:
    module.eval()
    with torch.no_grad():
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs, opset_version=OPSET,
                          dynamic_axes=dynamic, dynamo=False)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_bundle(planner: Planner, out_dir: str | Path, *, world_m: float, n_goals: int, n_robots: int,
                  spatial_horizon_m: float, training: dict | None = None, metrics: dict | None = None) -> Path:
    spec: ModelSpec = planner.spec
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f, m = spec.features, spec.neighbours
    z = torch.zeros
    graphs = {"encoder": "encoder.onnx", "decoder": "decoder.onnx", "swarm": "swarm.onnx"}
    _export(_Encoder(planner), (z(1, spec.obs_dim),), out / "encoder.onnx", ["obs"], ["h0"])
    for l in range(spec.layers):
        graphs[f"layer{l}"] = f"layer{l}.onnx"
        _export(_Layer(planner, l), (z(1, f), z(1, f), z(m, f), torch.ones(m)), out / f"layer{l}.onnx",
                ["h0", "h", "h_nbrs", "mask"], ["h_next"])
    _export(_Decoder(planner), (z(1, f),), out / "decoder.onnx", ["h"], ["s_tilde"])
    swarm = SwarmGraph(planner, world_m, n_goals, n_robots)
    _export(swarm, (torch.rand(6, 2) * world_m, torch.rand(6, 2) * world_m), out / "swarm.onnx",
            ["robots_ne_m", "goals_ne_m"], ["s_tilde"],
            {"robots_ne_m": {0: "n"}, "goals_ne_m": {0: "g"}, "s_tilde": {0: "n"}})
    manifest = {
        "format": BUNDLE_FORMAT,
        "model": spec.as_dict(),
        "observation": {"world_m": world_m, "n_goals": n_goals, "n_robots": n_robots,
                        "layout": "p/D_w (2) | goal rel/(2 D_w) (2 P_g) | goal mask (P_g) | "
                                  "robot rel/(2 D_w) (2 P_r) | robot mask (P_r); nearest first"},
        "spatial_horizon_m": spatial_horizon_m,
        "training": training or {},
        "metrics": metrics or {},
        "graphs": {name: {"file": fn, "sha256": sha256(out / fn)} for name, fn in graphs.items()},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    torch.save({"spec": spec.as_dict(), "state_dict": planner.state_dict()}, out / "weights.pt")
    return out
