"""The CLS scene-retrieval model: node encoder + scene embedding, graphs -> `[B, D]`.

B: graphs, D: descriptor width. Plain torch (no Lightning).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from sga.data.pair import to_dense

Graph = dict[str, Tensor]  # pos [n, 3], vl, text, size, edge_index [2, e]


GRAPH_KEYS = ("pos", "vl", "text", "size", "edge_index")


class SceneRetrievalModel(nn.Module):
    """Node encoder + :class:`sga.models.SceneEmbedding`: graphs -> CLS `[B, D]`.

    The plain-torch model behind :class:`sga.lit.RetrievalModule`.

    Args:
        encoder: a :class:`sga.models.encoders.NodeEncoder`.
        embedding: a :class:`sga.models.SceneEmbedding` whose input width is the
            encoder's `out_dim`.
    """

    def __init__(self, encoder: nn.Module, embedding: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.embedding = embedding

    def forward(
        self,
        pos: Tensor,
        edge_index: Tensor,
        index: Tensor,
        ptr: Tensor,
        vl: Tensor | None = None,
        text: Tensor | None = None,
        size: Tensor | None = None,
    ) -> Tensor:
        """L2-normalised CLS `[B, D]` of a flat batch of graphs.

        Args:
            pos: `[sum n, 3]`; edge_index `[2, E]`; index: graph of each node
                `[sum n]`; ptr: node offsets `[B+1]`; vl/text/size per node.
        """
        desc = self.encoder(pos, edge_index, vl=vl, text=text, size=size)
        dense, mask = to_dense(desc, index, ptr)  # [B, n_max, D]
        return self.embedding(dense, mask)

    def embed_side(self, batch: Any, side: int | str) -> Tensor:
        """CLS `[B, D]` of graph 0 or 1 of every pair of a GraphPair batch."""
        s = str(side)
        return self(
            batch[f"pos{s}"],
            batch[f"edge_index{s}"],
            batch[f"pos{s}_batch"],
            batch[f"pos{s}_ptr"],
            vl=batch.get(f"vl{s}"),
            text=batch.get(f"text{s}"),
            size=batch.get(f"size{s}"),
        )

    def embed_graphs(self, graphs: Sequence[Graph]) -> Tensor:
        """CLS `[len(graphs), D]` of loose graphs, in one batch."""
        flat = flatten_graphs(graphs, next(self.parameters()).device)
        return self(
            flat["pos"],
            flat["edge_index"],
            flat["index"],
            flat["ptr"],
            vl=flat.get("vl"),
            text=flat.get("text"),
            size=flat.get("size"),
        )


def flatten_graphs(
    graphs: Sequence[Graph], device: torch.device | str = "cpu"
) -> Graph:
    """Concatenate loose graphs into one flat batch (edge indices offset)."""
    counts = torch.tensor([g["pos"].shape[0] for g in graphs], dtype=torch.long)
    ptr = torch.zeros(len(graphs) + 1, dtype=torch.long)
    ptr[1:] = counts.cumsum(0)
    out: Graph = {
        "ptr": ptr.to(device),
        "index": torch.repeat_interleave(torch.arange(len(graphs)), counts).to(device),
        "edge_index": torch.cat(
            [g["edge_index"].long() + int(ptr[i]) for i, g in enumerate(graphs)]
            or [torch.zeros(2, 0, dtype=torch.long)],
            dim=1,
        ).to(device),
    }
    for key in ("pos", "vl", "text", "size"):
        if graphs and graphs[0].get(key) is not None:
            out[key] = torch.cat([g[key].float() for g in graphs]).to(device)
    return out


def graphs_of_batch(batch: Any, side: int | str) -> list[Graph]:
    """Split graph 0 or 1 of every pair of a GraphPair batch into loose graphs."""
    s = str(side)
    ptr = batch[f"pos{s}_ptr"].tolist()
    index = batch[f"pos{s}_batch"]
    ei = batch[f"edge_index{s}"]
    owner = index[ei[1]] if ei.numel() else ei.new_zeros(0)
    out: list[Graph] = []
    for b in range(len(ptr) - 1):
        a, z = ptr[b], ptr[b + 1]
        g: Graph = {"edge_index": ei[:, owner == b] - a}
        for key in ("pos", "vl", "text", "size"):
            x = batch.get(f"{key}{s}")
            if x is not None:
                g[key] = x[a:z]
        out.append(g)
    return out
