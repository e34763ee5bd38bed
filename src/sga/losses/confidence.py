"""LightGlue's token-confidence loss (adaptive depth). B: pairs, M/N: nodes of
graph 0/1 (padded), L: matcher layers."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor


def token_confidence_loss(
    logits: list[tuple[Tensor, Tensor]],
    layers_la: list[Tensor],
    final: Tensor,
    mask0: Tensor,
    mask1: Tensor,
) -> Tensor:
    """BCE `[B]` of each layer's token confidence against "this layer's argmax is
    the final layer's", averaged over the real nodes and the layers.

    Args:
        logits: per layer but the last, the confidence logits `([B, M], [B, N])`
            (LightGlue3D's ``confidence_logits``).
        layers_la: the same layers' log-assignments `[B, M+1, N+1]`.
        final: the final log-assignment `[B, M+1, N+1]`.
        mask0: `[B, M]` bool; mask1: `[B, N]` bool.
    """
    b = final.shape[0]
    total = final.new_zeros(b)
    if not logits:
        return total
    final = final.detach()
    f0, f1 = final[:, :-1, :].argmax(-1), final[:, :, :-1].argmax(-2)
    w0, w1 = mask0.to(final.dtype), mask1.to(final.dtype)
    cnt = (w0.sum(-1) + w1.sum(-1)).clamp(min=1.0)
    for (l0, l1), la in zip(logits, layers_la, strict=True):
        la = la.detach()
        t0 = (la[:, :-1, :].argmax(-1) == f0).to(final.dtype)
        t1 = (la[:, :, :-1].argmax(-2) == f1).to(final.dtype)
        bce0 = F.binary_cross_entropy_with_logits(l0, t0, reduction="none")
        bce1 = F.binary_cross_entropy_with_logits(l1, t1, reduction="none")
        total = total + ((bce0 * w0).sum(-1) + (bce1 * w1).sum(-1)) / cnt
    return total / len(logits)
