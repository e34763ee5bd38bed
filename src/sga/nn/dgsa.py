"""Distance-gated spatial attention. N: nodes, E: edges, T: neighbour pairs,
C: channels, H: heads, Dh: head dim, P: distance-encoding dim."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import scatter, softmax

from sga.nn.positional import sinusoidal_encoding


def neighbour_pairs(edge_index: Tensor, num_nodes: int) -> tuple[Tensor, Tensor]:
    """Ordered pairs of edges into the same centre with different sources.

    For every centre i and every ordered pair (j, k), j != k, of its neighbours this
    returns the edge ids of j -> i and k -> i. Built without a Python loop over
    nodes: edges are grouped by centre and each edge is paired with its group.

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
          row 1 = centre i), optional precomputed :func:`neighbour_pairs`.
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
        pairs: tuple[Tensor, Tensor] | None = None,
    ) -> Tensor:
        """Update node features `[N, C]` from their neighbourhoods (see class doc)."""
        n, c, h, dh, p = (
            x.shape[0],
            self.channels,
            self.heads,
            self.head_dim,
            self.pe_dim,
        )
        src, dst = edge_index[0], edge_index[1]
        if pairs is None:
            pairs = neighbour_pairs(edge_index, n)
        e_ij, e_ik = pairs

        # one matmul for every node-side projection: q (c->n) and the c_j parts
        lins = (
            self.lin_key,
            self.lin_value,
            self.lin_query_nn,
            self.lin_key_nn,
            self.lin_value_nn,
        )
        w_node = torch.cat([self.lin_query.weight] + [m.weight[:, p:] for m in lins])
        b_node = torch.cat([self.lin_query.bias] + [m.bias for m in lins])
        node = F.linear(x, w_node, b_node).view(n, 6, h, dh)  # [N, 6, H, Dh]

        d_ij = (pos[src] - pos[dst]).norm(dim=-1)  # [E]
        pe = sinusoidal_encoding(d_ij, p, self.pe_scale, self.pe_max_period)  # [E, P]
        w_pe = torch.cat([m.weight[:, :p] for m in lins])  # [5C, P]
        edge = F.linear(pe, w_pe).view(-1, 5, h, dh)  # [E, 5, H, Dh]
        g_ij = self.gate(d_ij)

        # centre -> neighbour attention through MessagePassing
        o_cn = self.propagate(
            edge_index,
            q=node[:, 0],
            kc=node[:, 1],
            vc=node[:, 2],
            pe_k=edge[:, 0],
            pe_v=edge[:, 1],
            gate=g_ij,
            size=(n, n),
        )  # [N, H, Dh]

        # neighbour -> neighbour attention over pairs (j, k) of each centre
        q_nn = node[src, 3] + edge[:, 2]  # [E, H, Dh] = W'_q h_ij
        k_nn = node[src, 4] + edge[:, 3]
        v_nn = node[src, 5] + edge[:, 4]
        d_jk = (pos[src[e_ij]] - pos[src[e_ik]]).norm(dim=-1)  # [T]
        beta = (q_nn[e_ij] * k_nn[e_ik]).sum(-1) / math.sqrt(dh)  # [T, H]
        beta = beta * self.gate(d_jk).unsqueeze(-1)
        beta = softmax(beta, e_ij, num_nodes=edge_index.shape[1])  # over k, per (i, j)
        beta = F.dropout(beta, p=self.dropout, training=self.training)
        o_pair = scatter(
            v_nn[e_ik] * beta.unsqueeze(-1), e_ij, 0, dim_size=edge_index.shape[1]
        )  # [E, H, Dh]
        deg = torch.bincount(dst, minlength=n).clamp(min=1).to(x.dtype)
        o_nn = scatter(o_pair, dst, 0, dim_size=n) / deg.view(n, 1, 1)  # [N, H, Dh]

        out = self.lin_out((o_cn + o_nn).reshape(n, c))
        return self.norm(x + out)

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
