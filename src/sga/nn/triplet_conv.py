"""Triplet (T-GNN) layer. N: nodes, E: edges, T: triplets, C: channels, H: heads,
Dh: head dim, P: encoding dim."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.utils import scatter, softmax

from sga.nn.positional import sinusoidal_encoding


def anticlockwise_triplets(
    pos: Tensor, edge_index: Tensor, num_nodes: int
) -> tuple[Tensor, Tensor, Tensor]:
    """Consecutive neighbour pairs of each centre, ordered anticlockwise in xy.

    The neighbours j of each centre i are sorted by the azimuth of `pos_j - pos_i`
    in the xy plane; every neighbour is paired with its anticlockwise successor
    (cyclically). Centres with fewer than two neighbours give no triplet.

    Returns:
        `(e_ij, e_ik, angle)`: edge ids `[T]` of j -> i and k -> i and the
        anticlockwise xy angle from `j - i` to `k - i` in `[0, 2 pi)` `[T]`.
    """
    src, dst = edge_index[0], edge_index[1]
    rel = pos[src] - pos[dst]
    az = torch.atan2(rel[:, 1], rel[:, 0])  # [E]
    order = torch.argsort(az, stable=True)
    order = order[torch.argsort(dst[order], stable=True)]  # by centre, then azimuth
    deg = torch.bincount(dst, minlength=num_nodes)
    start = torch.cumsum(deg, 0) - deg
    dst_s = dst[order]
    local = torch.arange(dst.numel(), device=pos.device) - start[dst_s]
    deg_s = deg[dst_s]
    keep = deg_s >= 2
    nxt = start[dst_s] + (local + 1) % deg_s.clamp(min=1)
    e_ij, e_ik = order[keep], order[nxt[keep]]
    angle = torch.remainder(az[e_ik] - az[e_ij], 2 * math.pi)
    return e_ij, e_ik, angle


class TripletConv(nn.Module):
    r"""Triplet attention layer after SG-Reg's T-GNN, as OpenSGA describes it.

    Each triplet (i, j, k) of a centre and two anticlockwise-consecutive
    neighbours is described by :math:`c_j`, :math:`c_k` and a geometric code
    :math:`t = [\mathrm{PE}(d_{ij}) \Vert \mathrm{PE}(d_{ik}) \Vert
    \cos(m\theta), \sin(m\theta)]`; the centre attends over its triplets:
    :math:`\tilde c_i = \mathrm{LN}(c_i + W_o \sum_t \mathrm{softmax}_t(q_i^\top
    k_t / \sqrt{d_h}) v_t)` with :math:`k_t = W^a_k c_j + W^b_k c_k + W^t_k t`
    (same for :math:`v`). The xy angle makes it yaw-invariant only.

    Args:
        channels: feature width C (divisible by `heads`).
        heads: attention heads.
        dropout: dropout on the attention weights.
        pe_dim: width P of each distance / angle code.
        pe_scale: distances are multiplied by this before encoding.
    """

    def __init__(
        self,
        channels: int,
        heads: int = 8,
        dropout: float = 0.1,
        pe_dim: int = 32,
        pe_scale: float = 10.0,
    ):
        super().__init__()
        if channels % heads:
            raise ValueError(f"channels={channels} not divisible by heads={heads}")
        self.channels, self.heads, self.dropout = channels, heads, dropout
        self.pe_dim, self.pe_scale = pe_dim, pe_scale
        self.lin_node = nn.Linear(channels, 5 * channels)  # q, k_j, k_k, v_j, v_k
        self.lin_geo = nn.Linear(3 * pe_dim, 2 * channels, bias=False)  # k_t, v_t
        self.lin_out = nn.Linear(channels, channels)
        self.norm = nn.LayerNorm(channels)

    def geometry(self, pos: Tensor, edge_index: Tensor, triplets: tuple) -> Tensor:
        """Geometric code `[T, 3P]` of each triplet."""
        e_ij, e_ik, angle = triplets
        src, dst = edge_index[0], edge_index[1]
        d = (pos[src] - pos[dst]).norm(dim=-1)
        p = self.pe_dim
        m = torch.arange(1, p // 2 + 1, device=pos.device, dtype=pos.dtype)
        ang = angle.unsqueeze(-1) * m
        return torch.cat(
            [
                sinusoidal_encoding(d[e_ij], p, self.pe_scale),
                sinusoidal_encoding(d[e_ik], p, self.pe_scale),
                ang.cos(),
                ang.sin(),
            ],
            -1,
        )

    def forward(
        self,
        x: Tensor,
        pos: Tensor,
        edge_index: Tensor,
        triplets: tuple[Tensor, Tensor, Tensor] | None = None,
    ) -> Tensor:
        """Update node features `[N, C]` (see :func:`anticlockwise_triplets`)."""
        n, c, h = x.shape[0], self.channels, self.heads
        dh = c // h
        if triplets is None:
            triplets = anticlockwise_triplets(pos, edge_index, n)
        e_ij, e_ik, _ = triplets
        src, dst = edge_index[0], edge_index[1]
        node = self.lin_node(x).view(n, 5, h, dh)
        geo = self.lin_geo(self.geometry(pos, edge_index, triplets)).view(-1, 2, h, dh)
        j, k, centre = src[e_ij], src[e_ik], dst[e_ij]
        key = node[j, 1] + node[k, 2] + geo[:, 0]  # [T, H, Dh]
        val = node[j, 3] + node[k, 4] + geo[:, 1]
        alpha = (node[centre, 0] * key).sum(-1) / math.sqrt(dh)  # [T, H]
        alpha = softmax(alpha, centre, num_nodes=n)
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)
        o = scatter(val * alpha.unsqueeze(-1), centre, 0, dim_size=n)  # [N, H, Dh]
        return self.norm(x + self.lin_out(o.reshape(n, c)))
