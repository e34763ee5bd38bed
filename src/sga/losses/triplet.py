"""Scene-embedding loss. B: batch of (anchor, positive) pairs, D: embedding width."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class TripletLoss(nn.Module):
    """Triplet margin loss with the hardest in-batch negative.

    For anchor a_i (query graph) and positive p_i (its scan graph), the negative
    is the closest positive p_j of another sample, `j != i` (and with a different
    label when `labels` are given, so scans of the same scene are not negatives):
    `max(d(a_i, p_i) - d(a_i, p_n) + margin, 0)`. A sample without any negative
    gets 0.

    Args:
        margin: the margin m.
    """

    def __init__(self, margin: float = 0.5):
        super().__init__()
        self.margin = margin

    def forward(
        self, anchor: Tensor, positive: Tensor, labels: Tensor | None = None
    ) -> dict[str, Tensor]:
        """Per-sample `[B]`: ``total``, ``d_ap``, ``d_an`` (0 where there is no
        negative) and ``has_negative`` (1.0 / 0.0).

        Args:
            anchor: `[B, D]`; positive: `[B, D]`.
            labels: optional `[B]` ids; equal ids are never negatives.
        """
        b = anchor.shape[0]
        diff = anchor.unsqueeze(1) - positive.unsqueeze(0)  # [B, B, D]
        dist = diff.pow(2).sum(-1).clamp(min=1e-12).sqrt()
        d_ap = dist.diagonal()
        neg = ~torch.eye(b, dtype=torch.bool, device=anchor.device)
        if labels is not None:
            neg &= labels.view(-1, 1) != labels.view(1, -1)
        d_an = dist.masked_fill(~neg, float("inf")).amin(1) if b else d_ap
        has = neg.any(1)
        loss = torch.relu(d_ap - torch.where(has, d_an, d_ap) + self.margin)
        hasf = has.to(loss.dtype)
        return {
            "total": loss * hasf,
            "d_ap": d_ap,
            "d_an": torch.where(has, d_an, torch.zeros_like(d_an)),
            "has_negative": hasf,
        }
