"""GATP-f1 (the paper's planner) and the ablations GCN-f1 and GATP-f2, in torch.

Every stage is written for a batch of robots so the same code serves training (all
robots of all graphs at once), the per-robot ONNX graphs and the batched swarm graph:
    encode(o) -> h0;  layer(l, h0, h, h_nbrs (B, M, F), mask (B, M)) -> h';  decode(h) -> s~
Masked neighbours are excluded from the softmax; a robot with no neighbour gets
h_hat = 0 exactly (docs/design.md §5), in training and in the exported graphs alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

ARCHITECTURES = ("gatp-f1", "gcn-f1", "gatp-f2")


@dataclass(frozen=True)
class ModelSpec:
    architecture: str = "gatp-f1"
    obs_dim: int = 26
    features: int = 64  # F
    heads: int = 3  # K
    layers: int = 2  # L
    neighbours: int = 2  # M
    out_dim: int = 2
    # The observation's relative offsets are (q - p) / (2 D_w): a robot 0.2 m from its goal sees
    # 0.005, which an MLP at standard initialization cannot resolve from the other inputs, and
    # the learned policy then settles metres from its goals. The model scales those offsets by
    # this factor before its encoder (a fixed input normalization, part of every exported graph;
    # the observation itself stays docs/design.md's). docs/planner.md#input-scale has the experiment.
    relative_scale: float = 20.0

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {self.architecture!r}")
        if not 0 < self.relative_scale <= 1000:
            raise ValueError("relative_scale must be in (0, 1000]")

    def as_dict(self) -> dict:
        return asdict(self)


def mlp(n_in: int, n_hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_hidden), nn.LeakyReLU(0.01), nn.Linear(n_hidden, n_out))


class GatAggregate(nn.Module):
    """K-head graph attention over the masked neighbours, heads combined with max."""

    def __init__(self, f: int, heads: int) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.empty(heads, f, f))
        self.a_self = nn.Parameter(torch.empty(heads, f))
        self.a_nbr = nn.Parameter(torch.empty(heads, f))
        nn.init.xavier_uniform_(self.w)
        nn.init.xavier_uniform_(self.a_self)
        nn.init.xavier_uniform_(self.a_nbr)

    def forward(self, h: torch.Tensor, h_nb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        wh = torch.einsum("kfg,bg->bkf", self.w, h)  # (B, K, F)
        wn = torch.einsum("kfg,bmg->bkmf", self.w, h_nb)  # (B, K, M, F)
        e = (wh * self.a_self).sum(-1, keepdim=True) + (wn * self.a_nbr[None, :, None, :]).sum(-1)  # (B,K,M)
        e = nn.functional.leaky_relu(e, 0.2)
        valid = mask[:, None, :] > 0.5
        e = torch.where(valid, e, torch.full_like(e, -1e9))
        alpha = torch.softmax(e, dim=-1) * valid  # exactly 0 for masked, all 0 when none valid
        h_bar = torch.tanh((alpha[..., None] * wn).sum(-2))  # (B, K, F)
        return h_bar.max(dim=1).values


class GcnAggregate(nn.Module):
    """1-hop graph filter h_hat = tanh(W0 h_i + W1 sum_j h_j); no neighbour: h_hat = 0."""

    def __init__(self, f: int) -> None:
        super().__init__()
        self.w0 = nn.Linear(f, f, bias=False)
        self.w1 = nn.Linear(f, f, bias=False)

    def forward(self, h: torch.Tensor, h_nb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        agg = (h_nb * mask[..., None]).sum(1)
        any_nb = (mask.sum(-1, keepdim=True) > 0.5).to(h.dtype)
        return torch.tanh(self.w0(h) + self.w1(agg)) * any_nb


class Planner(nn.Module):
    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        self.spec = spec
        f = spec.features
        if spec.obs_dim != 26 and spec.relative_scale != 1.0:
            raise ValueError("relative_scale assumes the 26-float observation (P_g = 5, P_r = 3)")
        scale = torch.ones(spec.obs_dim)
        scale[2:12] = spec.relative_scale  # P_g = 5 goal offsets (docs/design.md §5 layout)
        scale[17:23] = spec.relative_scale  # P_r = 3 robot offsets
        self.register_buffer("input_scale", scale, persistent=False)
        self.encoder = mlp(spec.obs_dim, f, f)
        if spec.architecture == "gcn-f1":
            self.aggregate = nn.ModuleList(GcnAggregate(f) for _ in range(spec.layers))
        else:
            self.aggregate = nn.ModuleList(GatAggregate(f, spec.heads) for _ in range(spec.layers))
        n_upd = 2 * f if spec.architecture.endswith("f1") else f
        self.update = nn.ModuleList(mlp(n_upd, f, f) for _ in range(spec.layers))
        self.decoder = mlp(f, f, spec.out_dim)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(obs * self.input_scale)

    def layer(self, l: int, h0: torch.Tensor, h: torch.Tensor, h_nb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h_hat = self.aggregate[l](h, h_nb, mask)
        if self.spec.architecture.endswith("f1"):
            return self.update[l](torch.cat([h0, h_hat], dim=-1))
        return h + self.update[l](h_hat)

    def decode(self, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.decoder(h))

    def forward_graph(self, obs: torch.Tensor, nbr_idx: torch.Tensor, nbr_mask: torch.Tensor) -> torch.Tensor:
        """Centralized inference over one graph or a batch of graphs flattened to (B, ...).

        ``nbr_idx`` indexes rows of ``obs``.
        """
        h0 = self.encode(obs)
        h = h0
        for l in range(self.spec.layers):
            h = self.layer(l, h0, h, h[nbr_idx], nbr_mask)
        return self.decode(h)
