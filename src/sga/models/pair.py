"""Encoder + matcher over a batch of pairs. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

from torch import Tensor, nn
from torch_geometric.data import Batch

from sga.data.pair import dense_batch, to_dense


class PairModel(nn.Module):
    """Encoder (shared by both graphs) + matcher: a batch of pairs -> scores.

    The plain-torch model behind :class:`AlignmentModule` and
    :class:`sga.Aligner`; it never imports Lightning.

    Args:
        encoder: a :class:`sga.models.encoders.NodeEncoder`.
        matcher: :class:`sga.models.CosineMatcher` or :class:`sga.models.LightGlue3D`.
    """

    def __init__(self, encoder: nn.Module, matcher: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.matcher = matcher

    def forward(self, batch: Batch) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Returns the matcher output (`log_assignment [B, M+1, N+1]`, ...) and the
        dense batch (`pos0 [B, M, 3]`, `mask0 [B, M]`, `matches0 [B, M]`, ...)."""
        dense = dense_batch(batch, keys=("pos",))
        for side in "01":
            desc = self.encoder(
                batch[f"pos{side}"],
                batch[f"edge_index{side}"],
                vl=batch.get(f"vl{side}"),
                text=batch.get(f"text{side}"),
                size=batch.get(f"size{side}"),
            )
            dense[f"desc{side}"], _ = to_dense(
                desc, batch[f"pos{side}_batch"], batch[f"pos{side}_ptr"]
            )
        out = self.matcher(
            dense["desc0"],
            dense["desc1"],
            dense["pos0"],
            dense["pos1"],
            dense["mask0"],
            dense["mask1"],
        )
        return out, dense
