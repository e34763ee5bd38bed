"""Mutual-nearest-neighbour allocator. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

import torch

MNN_THRESHOLD = 0.2  # the paper's MNN threshold for H models (L models: 0.1)


@torch.no_grad()
def mnn(
    scores: torch.Tensor,
    threshold: float,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    dustbin: bool = True,
) -> torch.Tensor:
    """Mutual nearest neighbours with a score above `threshold` (one-to-one).

    Node i of graph 0 is matched to j when j is the best node of graph 1 for i, i is
    the best node of graph 0 for j, and ``scores[i, j] > threshold`` (strictly, as in
    LightGlue's ``filter_matches``). Ties in a row or column go to the lower index,
    so every j is the best of at most one i and the result is one-to-one. The
    dustbin row and column take no part in the nearest-neighbour search.

    Args:
        scores: match probabilities `[B, M+1, N+1]` (``dustbin=True``) or `[B, M, N]`
            (``dustbin=False``).
        threshold: minimal score (paper: 0.2 for LightGlue3D, 0.1 for the
            efficient matcher).
        mask0: `[B, M]` bool, True = real node; None = all real.
        mask1: `[B, N]` bool, True = real node; None = all real.
        dustbin: whether `scores` carries the dustbin row and column.

    Returns:
        matches0 `[B, M]` long: index into graph 1, -1 for unmatched and padding.
    """
    s = scores[:, :-1, :-1] if dustbin else scores
    b, m, n = s.shape
    out = torch.full((b, m), -1, dtype=torch.long, device=s.device)
    if m == 0 or n == 0:
        return out
    s = s.float() if not s.is_floating_point() else s
    valid = torch.ones_like(s, dtype=torch.bool)
    if mask0 is not None:
        valid = valid & mask0.bool()[:, :, None]
    if mask1 is not None:
        valid = valid & mask1.bool()[:, None, :]
    s = s.masked_fill(~valid, float("-inf"))
    best0 = s.argmax(dim=2)  # [B, M] first maximum
    best1 = s.argmax(dim=1)  # [B, N]
    score0 = s.gather(2, best0[:, :, None])[:, :, 0]  # [B, M]
    arange0 = torch.arange(m, device=s.device)[None]
    mutual = best1.gather(1, best0) == arange0
    keep = mutual & (score0 > threshold) & torch.isfinite(score0)
    return torch.where(keep, best0, out)
