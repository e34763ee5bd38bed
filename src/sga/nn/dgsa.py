"""Distance-gated spatial attention. N: nodes, E: edges, T: neighbour pairs,
C: channels, H: heads, Dh: head dim, P: distance-encoding dim."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import softmax

from sga.nn.linear import linear
from sga.nn.positional import sinusoidal_encoding


def neighbour_pairs(edge_index: Tensor, num_nodes: int) -> tuple[Tensor, Tensor]:
    """Ordered pairs of edges into the same centre with different sources.

    For every centre i and every ordered pair (j, k), j != k, of its neighbours this
    returns the edge ids of j -> i and k -> i. Built without a Python loop over
    nodes: edges are grouped by centre and each edge is paired with its group.
    This is the explicit triplet list (for inspection and tests); DGSAConv works
    on the equivalent padded :func:`neighbour_table`, which needs no `[T, C]`
    gathers.

    Args:
        edge_index: `[2, E]`, row 0 = neighbour j, row 1 = centre i.
        num_nodes: number of nodes N.

    Returns:
        `(e_ij, e_ik)`, two long tensors `[T]` with `T = sum_i deg_i (deg_i - 1)`
        (fewer when there are duplicate edges).
    """
    src, dst = edge_index[0], edge_index[1]
    e = dst.numel()
    device = edge_index.device
    if e == 0:
        empty = torch.empty(0, dtype=torch.long, device=device)
        return empty, empty
    perm = torch.argsort(dst, stable=True)
    dst_s, src_s = dst[perm], src[perm]
    deg = torch.bincount(dst, minlength=num_nodes)
    start = torch.cumsum(deg, 0) - deg  # [N] first sorted position of each centre
    cnt = deg[dst_s]  # [E] group size of each sorted edge
    pos1 = torch.repeat_interleave(torch.arange(e, device=device), cnt)
    first = torch.cumsum(cnt, 0) - cnt
    offs = torch.arange(pos1.numel(), device=device) - first[pos1]
    pos2 = start[dst_s[pos1]] + offs
    keep = (pos1 != pos2) & (src_s[pos1] != src_s[pos2])
    return perm[pos1[keep]], perm[pos2[keep]]


# DGSAConv's neighbour pairs: elementwise shifts up to this many slots per
# centre, a batched product above (bench/bench_dgsa_pairs.py)
ROLL_MAX_K = 5


class NeighbourTable(NamedTuple):
    """Edges grouped by centre: `perm [E]` sorts the edges by centre (stable),
    `slot [E]` is the sorted edge's place `i * K + r` in a padded `[N, K]` table of
    neighbour slots, `k` = K, the largest in-degree."""

    perm: Tensor
    slot: Tensor
    k: int


def neighbour_table(edge_index: Tensor, num_nodes: int) -> NeighbourTable:
    """Vectorised neighbour-slot table of `edge_index` `[2, E]` (see
    :class:`NeighbourTable`); the neighbour pairs of a centre are the ordered
    pairs of its slots."""
    dst = edge_index[1]
    e = dst.numel()
    perm = torch.argsort(dst, stable=True)
    dst_s = dst[perm]
    deg = torch.bincount(dst, minlength=num_nodes)
    k = int(deg.max()) if e else 0
    start = torch.cumsum(deg, 0) - deg
    local = torch.arange(e, device=dst.device) - start[dst_s]
    return NeighbourTable(perm, dst_s * k + local, k)


class DistanceGate(nn.Module):
    """g(d) = sigmoid(MLP(d)): a two-layer MLP of a distance, a scalar in (0, 1).

    Args:
        hidden: hidden width of the MLP.
    """

    def __init__(self, hidden: int = 32):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(1, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, d: Tensor) -> Tensor:
        """`[*]` distances -> `[*]` gates."""
        return torch.sigmoid(self.mlp(d.unsqueeze(-1))).squeeze(-1)


class DGSAConv(MessagePassing):
    r"""Distance-gated spatial attention layer (OpenSGA, Section 4.1, "Encoder").

    With :math:`h_{ij} = \mathrm{PE}(d_{ij}) \Vert c_j` and a distance gate
    :math:`g(d) = \sigma(\mathrm{MLP}(d))` (shared by both attentions):

    .. math::
        \alpha_{ij} = g(d_{ij}) \frac{(W_q c_i)^\top W_k h_{ij}}{\sqrt{d_h}},\quad
        o^{cn}_i = \sum_{j \in \mathcal{N}(i)} \mathrm{softmax}_j(\alpha_{ij})
        W_v h_{ij}

        \beta_{jk} = g(d_{jk}) \frac{(W'_q h_{ij})^\top W'_k h_{ik}}{\sqrt{d_h}},\quad
        o^{nn}_i = \frac{1}{|\mathcal{N}(i)|} \sum_{j} \sum_{k \neq j}
        \mathrm{softmax}_k(\beta_{jk}) W'_v h_{ik}

        \tilde c_i = \mathrm{LayerNorm}(c_i + W_o (o^{cn}_i + o^{nn}_i))

    per head (`heads` heads of `channels / heads` dims, concatenated). A linear map
    of :math:`[\mathrm{PE} \Vert c_j]` is split as :math:`W^{pe} \mathrm{PE} + W^c
    c_j`: the `c` part is projected once per node and gathered, only the small PE
    part is per-edge work. Positions enter only through distances, so the layer is
    invariant to rigid motions of `pos`. Nodes with no neighbours get
    :math:`o = 0`; nodes with one neighbour get :math:`o^{nn} = 0`.

    Args:
        channels: feature width C (divisible by `heads`).
        heads: attention heads.
        dropout: dropout on the attention weights.
        pe_dim: width P of the sinusoidal distance encoding.
        pe_scale: distances are multiplied by this before encoding.
        pe_max_period: longest period of the encoding (scaled units).
        gate_hidden: hidden width of the distance gate MLP.

    Shapes:
        - input: x `[N, C]`, pos `[N, 3]`, edge_index `[2, E]` (row 0 = neighbour j,
          row 1 = centre i), optional precomputed :func:`neighbour_table`.
        - output: `[N, C]`.
    """

    def __init__(
        self,
        channels: int,
        heads: int = 8,
        dropout: float = 0.1,
        pe_dim: int = 32,
        pe_scale: float = 10.0,
        pe_max_period: float = 1000.0,
        gate_hidden: int = 32,
    ):
        super().__init__(aggr="add", node_dim=0)
        if channels % heads:
            raise ValueError(f"channels={channels} not divisible by heads={heads}")
        self.channels, self.heads, self.dropout = channels, heads, dropout
        self.head_dim = channels // heads
        self.pe_dim, self.pe_scale, self.pe_max_period = pe_dim, pe_scale, pe_max_period
        hdim = pe_dim + channels  # width of h_ij = [PE(d_ij) || c_j]
        self.lin_query = nn.Linear(channels, channels)
        self.lin_key = nn.Linear(hdim, channels)
        self.lin_value = nn.Linear(hdim, channels)
        self.lin_query_nn = nn.Linear(hdim, channels)
        self.lin_key_nn = nn.Linear(hdim, channels)
        self.lin_value_nn = nn.Linear(hdim, channels)
        self.lin_out = nn.Linear(channels, channels)
        self.gate = DistanceGate(gate_hidden)
        self.norm = nn.LayerNorm(channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        for lin in (
            self.lin_query,
            self.lin_key,
            self.lin_value,
            self.lin_query_nn,
            self.lin_key_nn,
            self.lin_value_nn,
            self.lin_out,
        ):
            lin.reset_parameters()
        for m in self.gate.mlp:
            if isinstance(m, nn.Linear):
                m.reset_parameters()
        self.norm.reset_parameters()

    def forward(
        self,
        x: Tensor,
        pos: Tensor,
        edge_index: Tensor,
        table: NeighbourTable | None = None,
    ) -> Tensor:
        """Update node features `[N, C]` from their neighbourhoods (see class doc).

        `table` is :func:`neighbour_table` of `edge_index` (computed when None;
        pass it to share it between layers).
        """
        n, c, h, dh = x.shape[0], self.channels, self.heads, self.head_dim
        p = self.pe_dim
        if table is None:
            table = neighbour_table(edge_index, n)
        perm, slot, k = table
        src, dst = edge_index[0, perm], edge_index[1, perm]  # sorted by centre
        e = src.numel()

        # node-side parts of every projection (c_j part of W [PE || c_j]) and
        # per-edge PE parts; separate matmuls keep the backward free of big cats
        def node_part(m: nn.Linear) -> Tensor:
            return linear(x, m.weight[:, p:], m.bias)

        q = linear(x, self.lin_query.weight, self.lin_query.bias).view(n, h, dh)
        kc, vc = node_part(self.lin_key).view(n, h, dh), node_part(self.lin_value)
        vc = vc.view(n, h, dh)
        d_ij = (pos[src] - pos[dst]).norm(dim=-1)  # [E]
        pe = sinusoidal_encoding(d_ij, p, self.pe_scale, self.pe_max_period)  # [E, P]
        pe_k = linear(pe, self.lin_key.weight[:, :p]).view(e, h, dh)
        pe_v = linear(pe, self.lin_value.weight[:, :p]).view(e, h, dh)

        # centre -> neighbour attention through MessagePassing
        o_cn = self.propagate(
            torch.stack([src, dst]),
            q=q,
            kc=kc,
            vc=vc,
            pe_k=pe_k,
            pe_v=pe_v,
            gate=self.gate(d_ij),
            size=(n, n),
        )  # [N, H, Dh]
        out = o_cn.reshape(n, c)
        if k >= 2:
            hv = [  # W' h_ij = W'^c c_j + W'^pe PE(d_ij), [E, C] each for q, k, v
                node_part(m).index_select(0, src) + linear(pe, m.weight[:, :p])
                for m in (self.lin_query_nn, self.lin_key_nn, self.lin_value_nn)
            ]
            out = out + self._neighbour_to_neighbour(hv, pos, src, slot, k)
        return self.norm(x + linear(out, self.lin_out.weight, self.lin_out.bias))

    def _neighbour_to_neighbour(
        self, hv: list[Tensor], pos: Tensor, src: Tensor, slot: Tensor, k: int
    ) -> Tensor:
        """o^nn `[N, C]` from per-edge `W'_q h_ij`, `W'_k h_ij`, `W'_v h_ij` `[E, C]`.

        The edges (sorted by centre) are laid out in a padded table `[N, K]` of
        neighbour slots, and each slot attends to every other slot of its centre
        (no gather of `[T, C]` pair tensors). Padding and duplicate sources are
        masked. Two equal ways to score the ordered pairs, chosen by K
        (``bench/bench_dgsa_pairs.py``): up to :data:`ROLL_MAX_K`, K - 1
        elementwise products with the table shifted by r = 1..K-1 (kNN k = 4,
        the default: 1.1x on one thread to 1.3x on two faster than a batched
        product of 4 x 4 blocks); above it, one batched product
        `[N, H, K, Dh] @ [N, H, Dh, K]` with the diagonal masked (k = 24: about
        3x faster than the shifts, whose cost and saved tensors grow with
        K^2 Dh).
        """
        c, h, dh = self.channels, self.heads, self.head_dim
        n = pos.shape[0]
        if slot.numel() == n * k:  # every centre has K neighbours: a reshape
            qry, key, val = (t.view(n, k, h, dh) for t in hv)
            src_pad = src
        else:
            qry, key, val = (
                t.new_zeros(n * k, c).index_copy(0, slot, t).view(n, k, h, dh)
                for t in hv
            )
            src_pad = src.new_full((n * k,), -1).index_copy(0, slot, src)
        sp = src_pad.view(n, k)
        p_src = pos.new_zeros(n * k, 3).index_copy(0, slot, pos[src]).view(n, k, 3)
        if k <= ROLL_MAX_K:
            o = self._pairs_by_shifts(qry, key, val, p_src, sp)
        else:
            o = self._pairs_by_matmul(qry, key, val, p_src, sp)
        deg = (sp >= 0).sum(-1).clamp(min=1).to(o.dtype)
        return (o / deg.view(n, 1, 1)).reshape(n, c)

    def _pairs_by_shifts(
        self, qry: Tensor, key: Tensor, val: Tensor, p_src: Tensor, sp: Tensor
    ) -> Tensor:
        """Sum over slots j of `sum_k a_jk v_k` `[N, H, Dh]`: slot j attends to
        the slots `(j + r) mod K`, r = 1..K-1 (all k != j)."""
        k, dh = sp.shape[1], self.head_dim
        scores, dists, allowed = [], [], []
        for r in range(1, k):
            scores.append((qry * key.roll(-r, dims=1)).sum(-1))  # [N, K, H]
            dists.append((p_src - p_src.roll(-r, dims=1)).norm(dim=-1))  # [N, K]
            spr = sp.roll(-r, dims=1)
            allowed.append((sp >= 0) & (spr >= 0) & (sp != spr))
        beta = torch.stack(scores, 2) / math.sqrt(dh)  # [N, K, K-1, H]
        beta = beta * self.gate(torch.stack(dists, 2)).unsqueeze(-1)
        ok = torch.stack(allowed, 2)  # [N, K, K-1]
        beta = beta.masked_fill(~ok.unsqueeze(-1), -1e9)
        attn = torch.softmax(beta, dim=2)  # over k, per (i, j)
        attn = attn * ok.any(2, keepdim=True).unsqueeze(-1).to(attn.dtype)
        attn = F.dropout(attn, p=self.dropout, training=self.training)
        # sum_j sum_k a_jk v_k = sum_k (sum_j a_jk) v_k: pool the weights first
        w = sum(attn[:, :, r - 1].roll(r, dims=1) for r in range(1, k))  # [N, K, H]
        return (w.unsqueeze(-1) * val).sum(1)

    def _pairs_by_matmul(
        self, qry: Tensor, key: Tensor, val: Tensor, p_src: Tensor, sp: Tensor
    ) -> Tensor:
        """:meth:`_pairs_by_shifts` as one batched product per centre and head."""
        qry, key, val = (t.transpose(1, 2) for t in (qry, key, val))  # [N, H, K, Dh]
        beta = torch.matmul(qry, key.transpose(-1, -2)) / math.sqrt(self.head_dim)
        dists = (p_src.unsqueeze(2) - p_src.unsqueeze(1)).norm(dim=-1)  # [N, K, K]
        beta = beta * self.gate(dists).unsqueeze(1)  # [N, H, K, K]
        real = sp >= 0
        ok = (
            real.unsqueeze(2) & real.unsqueeze(1) & (sp.unsqueeze(2) != sp.unsqueeze(1))
        )
        beta = beta.masked_fill(~ok.unsqueeze(1), -1e9)
        attn = torch.softmax(beta, dim=-1)  # over k, per (i, j)
        attn = attn * ok.any(-1).unsqueeze(1).unsqueeze(-1).to(attn.dtype)
        attn = F.dropout(attn, p=self.dropout, training=self.training)
        w = attn.sum(2)  # [N, H, K]: pooled over j, as above
        return torch.matmul(w.unsqueeze(2), val).squeeze(2)  # [N, H, Dh]

    def message(
        self,
        q_i: Tensor,
        kc_j: Tensor,
        vc_j: Tensor,
        pe_k: Tensor,
        pe_v: Tensor,
        gate: Tensor,
        index: Tensor,
        ptr: Tensor | None,
        size_i: int | None,
    ) -> Tensor:
        """Gated attention of centre i over the edges j -> i: `[E, H, Dh]`."""
        alpha = (q_i * (kc_j + pe_k)).sum(-1) / math.sqrt(self.head_dim)  # [E, H]
        alpha = alpha * gate.unsqueeze(-1)
        alpha = softmax(alpha, index, ptr, size_i)
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)
        return (vc_j + pe_v) * alpha.unsqueeze(-1)

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.channels}, heads={self.heads}, "
            f"pe_dim={self.pe_dim})"
        )
