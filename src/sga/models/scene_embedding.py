"""Global scene embedding. B: graphs, M: nodes (padded), D: width."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SceneEmbedding(nn.Module):
    """CLS token over a graph's node descriptors -> L2-normalised global descriptor.

    A learnable CLS token is prepended to the node descriptors and an
    independent `layers`-layer multi-head self-attention encoder (pre-norm) is
    run with the padding mask; the CLS output, L2-normalised, is the embedding.
    An empty graph attends to the CLS token only and gives a finite vector.

    Args:
        dim: descriptor width D.
        heads: attention heads.
        layers: self-attention layers.
        dropout: dropout inside the layers.
        input_dim: node descriptor width if different from `dim` (adds a projection).
    """

    def __init__(
        self,
        dim: int = 512,
        heads: int = 8,
        layers: int = 2,
        dropout: float = 0.0,
        input_dim: int | None = None,
    ):
        super().__init__()
        in_dim = input_dim or dim
        self.input_proj = nn.Linear(in_dim, dim) if in_dim != dim else nn.Identity()
        self.cls = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(
            dim,
            heads,
            dim_feedforward=2 * dim,
            dropout=dropout,
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def forward(self, desc: Tensor, mask: Tensor | None = None) -> Tensor:
        """Node descriptors `[B, M, Din]` + mask `[B, M]` (True = real) -> `[B, D]`."""
        b, m = desc.shape[:2]
        if mask is None:
            mask = torch.ones(b, m, dtype=torch.bool, device=desc.device)
        x = self.input_proj(desc.masked_fill(~mask.unsqueeze(-1), 0.0))
        x = torch.cat([self.cls.expand(b, -1, -1).to(x.dtype), x], dim=1)
        keep = torch.cat([mask.new_ones(b, 1), mask.bool()], dim=1)
        x = self.encoder(x, src_key_padding_mask=~keep)
        return F.normalize(x[:, 0], dim=-1)
