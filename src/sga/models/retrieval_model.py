"""The CLS scene-retrieval model: node encoder + scene embedding, graphs -> `[B, D]`.

B: graphs, D: descriptor width. Plain torch (no Lightning).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import Tensor, nn
from torch_geometric.data import Data

from sga.data.graph import batch_graphs, node_masks
from sga.data.pair import to_dense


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
        vl_mask: Tensor | None = None,
        text_mask: Tensor | None = None,
    ) -> Tensor:
        """L2-normalised CLS `[B, D]` of a flat batch of graphs.

        Args:
            pos: `[sum n, 3]`; edge_index `[2, E]`; index: graph of each node
                `[sum n]`; ptr: node offsets `[B+1]`; vl/text/size per node;
                vl_mask/text_mask `[sum n]` bool, False where a node lacks it.
        """
        desc = self.encoder(
            pos,
            edge_index,
            vl=vl,
            text=text,
            size=size,
            vl_mask=vl_mask,
            text_mask=text_mask,
        )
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
            **node_masks(batch, s),
        )

    def embed_graphs(self, graphs: Sequence[Data]) -> Tensor:
        """CLS `[len(graphs), D]` of loose graphs, in one batch."""
        flat = batch_graphs(graphs, next(self.parameters()).device)
        return self(
            flat["pos"],
            flat["edge_index"],
            flat["batch"],
            flat["ptr"],
            vl=flat.get("vl"),
            text=flat.get("text"),
            size=flat.get("size"),
            **node_masks(flat),
        )
