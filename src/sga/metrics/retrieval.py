"""Recall@K of global scene descriptors. Q: queries, T: database entries, D: width."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


def ranks(query_emb: Tensor, db_emb: Tensor, target: Tensor) -> Tensor:
    """0-based rank `[Q]` of the best correct database entry by cosine similarity.

    Database entries are ordered by decreasing cosine similarity to the query;
    ties keep the database order (stable sort), so a result is reproducible.

    Args:
        query_emb: `[Q, D]`; db_emb: `[T, D]` (need not be normalised).
        target: `[Q]` long index of the correct entry (-1 = not in the database),
            or `[Q, T]` bool (True = a correct entry; several allowed).

    Returns:
        `[Q]` long; `T` (never a hit) for queries without a correct entry.
    """
    q, t = query_emb.shape[0], db_emb.shape[0]
    if target.dtype == torch.bool:
        correct = target
    else:
        correct = torch.zeros(q, t, dtype=torch.bool, device=target.device)
        ok = target >= 0
        correct[ok.nonzero().squeeze(1), target[ok]] = True
    if q == 0 or t == 0:
        return torch.full((q,), t, dtype=torch.long, device=query_emb.device)
    sim = nn.functional.normalize(query_emb.float(), dim=-1) @ (
        nn.functional.normalize(db_emb.float(), dim=-1).T
    )  # [Q, T]
    order = torch.sort(sim, dim=1, descending=True, stable=True).indices
    hit = correct.to(order.device).gather(1, order)  # [Q, T] in rank order
    pos = torch.arange(t, device=order.device).expand(q, t)
    return torch.where(hit, pos, t).amin(1)


def recall_at_k(
    query_emb: Tensor,
    db_emb: Tensor,
    target: Tensor,
    ks: Sequence[int] = (1, 5, 10, 20),
) -> dict[int, float]:
    """Recall@K: share of queries whose correct entry is among the K most similar.

    Args:
        query_emb: `[Q, D]` query CLS descriptors.
        db_emb: `[T, D]` database CLS descriptors.
        target: `[Q]` index of each query's database entry (-1 = absent: always a
            miss) or a `[Q, T]` bool mask of correct entries.
        ks: the K values (K > T is allowed and behaves like K = T).

    Returns:
        `{K: recall}`; 0.0 for every K when there are no queries.
    """
    r = ranks(query_emb, db_emb, target)
    if r.numel() == 0:
        return {int(k): 0.0 for k in ks}
    found = r < db_emb.shape[0]
    return {int(k): float(((r < k) & found).float().mean()) for k in ks}
