"""LightGlue3D's parts around its transformer: the per-pair normalisation of
positions, the per-layer assignment and token-confidence heads, and what point
pruning sets aside. B: pairs, M/N: nodes of graph 0/1 (padded), D: width,
T: packed real tokens of both graphs."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sga.models.assignment import DUSTBINS, sigmoid_log_double_softmax
from sga.nn.attention import Tokens
from sga.nn.linear import Linear


def normalize_positions(
    pos0: Tensor, pos1: Tensor, mask0: Tensor, mask1: Tensor
) -> tuple[Tensor, Tensor]:
    """Centre each graph on its masked mean; divide both by one scale per pair.

    The scale is the largest distance of a real node to its graph's centre over
    both graphs, so the metric ratio between the graphs is kept. Padded rows -> 0.
    """

    def centre(p: Tensor, m: Tensor) -> tuple[Tensor, Tensor]:
        w = m.unsqueeze(-1).to(p.dtype)
        c = (p * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp(min=1.0)
        q = (p - c) * w
        return q, q.norm(dim=-1).amax(-1) if q.shape[1] else q.new_zeros(q.shape[0])

    q0, r0 = centre(pos0.masked_fill(~mask0.unsqueeze(-1), 0.0), mask0)
    q1, r1 = centre(pos1.masked_fill(~mask1.unsqueeze(-1), 0.0), mask1)
    scale = torch.maximum(r0, r1)
    scale = torch.where(scale > 1e-6, scale, torch.ones_like(scale)).view(-1, 1, 1)
    return q0 / scale, q1 / scale


class MatchAssignment(nn.Module):
    """LightGlue's per-layer head: similarity + matchability logits."""

    def __init__(self, dim: int, dustbins: str = "matchability"):
        super().__init__()
        if dustbins not in DUSTBINS:
            raise ValueError(f"dustbins must be one of {DUSTBINS}, got {dustbins!r}")
        self.dustbins = dustbins
        self.final_proj = Linear(dim, dim)
        self.matchability = nn.Linear(dim, 1)

    def forward(
        self,
        desc0: Tensor,
        desc1: Tensor,
        mask0: Tensor,
        mask1: Tensor,
        bias: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """`(log_assignment [B, M+1, N+1], sim [B, M, N], z0 [B, M], z1 [B, N])`;
        `bias` `[B, M, N]` (float32) is added to the similarity."""
        d = desc0.shape[-1]
        m0 = self.final_proj(desc0) / d**0.25
        m1 = self.final_proj(desc1) / d**0.25
        sim = torch.einsum("bmd,bnd->bmn", m0, m1)
        z0 = self.matchability(desc0).squeeze(-1)
        z1 = self.matchability(desc1).squeeze(-1)
        acc = torch.promote_types(sim.dtype, torch.float32)  # bf16 layers: fp32 here
        sim, z0, z1 = sim.to(acc), z0.to(acc), z1.to(acc)
        if bias is not None:
            sim = sim + bias
        la = sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, self.dustbins)
        return la, sim, z0, z1


class TokenConfidence(nn.Module):
    """LightGlue's token confidence head (on detached descriptors)."""

    def __init__(self, dim: int):
        super().__init__()
        self.token = nn.Linear(dim, 1)

    def forward(self, desc0: Tensor, desc1: Tensor) -> tuple[Tensor, Tensor]:
        """Confidence logits `[B, M]`, `[B, N]`."""
        return (
            self.token(desc0.detach()).squeeze(-1),
            self.token(desc1.detach()).squeeze(-1),
        )


@dataclass
class PrunedNodes:
    """What point pruning set aside, in the layout `orig` of the unpruned tokens
    (T of them): the last descriptors `[T, D]` and matchability logits `[T]` of
    every token, and which rows of `orig` are still in play (`rows` `[T']`)."""

    orig: Tokens
    rows: Tensor
    desc: Tensor
    logit: Tensor

    @classmethod
    def start(cls, tokens: Tokens, x: Tensor, z: Tensor) -> PrunedNodes:
        rows = torch.arange(x.shape[0], device=x.device)
        return cls(tokens, rows, x.clone(), z.clone())

    def record(self, x: Tensor, z: Tensor | None = None) -> None:
        """Store the descriptors (and logits) of the rows still in play."""
        self.desc.index_copy_(0, self.rows, x)
        if z is not None:
            self.logit.index_copy_(0, self.rows, z)

    def set_aside(self, x: Tensor, z: Tensor, keep: Tensor) -> None:
        """Record the rows in play (`x` `[T', D]`, `z` `[T']`), then keep only
        those where `keep` `[T']` is True in play."""
        self.record(x, z)
        self.rows = self.rows[keep]

    def restore(
        self,
        la: Tensor,
        z0: Tensor,
        z1: Tensor,
        gone0: Tensor,
        gone1: Tensor,
        dustbins: str,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Pruned nodes (`gone0` `[B, M]`, `gone1` `[B, N]`) unmatched: the
        assignment `la` `[B, M+1, N+1]` (computed on the nodes in play) gets their
        dustbins, `z0`/`z1` their logits at pruning; with the descriptors
        `[B, M, D]`, `[B, N, D]` of all."""
        zp0, zp1 = self.orig.pad(self.logit.unsqueeze(-1).to(z0.dtype))
        z0 = torch.where(gone0, zp0.squeeze(-1), z0)
        z1 = torch.where(gone1, zp1.squeeze(-1), z1)
        m, n = gone0.shape[1], gone1.shape[1]
        la = la.clone()
        if dustbins == "complement":  # nothing matched: the dustbin holds it all
            d0, d1 = torch.zeros_like(z0), torch.zeros_like(z1)
        else:
            d0, d1 = F.logsigmoid(-z0), F.logsigmoid(-z1)
        la[:, :m, n] = torch.where(gone0, d0, la[:, :m, n])
        la[:, m, :n] = torch.where(gone1, d1, la[:, m, :n])
        x0, x1 = self.orig.pad(self.desc)
        return la, z0, z1, x0, x1
