"""Rerank by node matching (paper Table 7): the one rerank of both the in-memory
retrieval evaluation and the scene index on disk.

K: candidates kept by the CLS filter, Dc: CLS width.

The Top-K candidates of a query's CLS search are matched node-to-node with the
alignment model and reranked by the summed match probability
``sum_{(i,j) in M} P[i, j]`` ("direct") or by ``cos(CLS_q, CLS_t) * sum P``
("weighted", the paper's eq. "reranking"); "baseline" matches the query against
every stored graph.
"""

from __future__ import annotations

import time
from typing import Any, Literal, Protocol

import torch
from torch import Tensor, nn

from sga.index.database import Database, encode_query, match_scores, node_descriptors
from sga.models.retrieval_model import SceneRetrievalModel

Method = Literal["baseline", "direct", "weighted"]
METHODS = ("baseline", "direct", "weighted")


class Store(Protocol):
    """What a rerank reads: a :class:`~sga.index.Database` or a
    :class:`~sga.index.SceneIndex`."""

    def __len__(self) -> int: ...

    def search(self, query: Tensor, k: int) -> tuple[Tensor, Tensor]: ...

    def graphs(self, ids: Tensor, device: str = "cpu") -> Database: ...


@torch.no_grad()
def rerank(
    pair_model: nn.Module,
    query: Any,
    store: Store,
    method: Method = "weighted",
    k: int = 10,
    retrieval_model: SceneRetrievalModel | None = None,
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Retrieve the stored graph of one query.

    Args:
        pair_model: :class:`~sga.models.PairModel` (encoder + matcher).
        query: the query graph (a PyG ``Data``: :func:`sga.data.graph.graph_data`).
        store: the stored graphs, in memory or on disk.
        method: "baseline" (match every stored graph), "direct" or "weighted"
            (Top-`k` by CLS cosine, reranked).
        k: candidates kept by the CLS filter.
        retrieval_model: the CLS model ("direct" and "weighted").
        allocator: "mcf" or "mnn"; `params` are its keyword arguments.

    Returns:
        `best` (stored id of the chosen graph, -1 for none), `name`,
        `candidates` `[K]` ids (in CLS order; all graphs for the baseline),
        `scores` `[K]` (each candidate's rerank score), `time_s` (this query:
        encoding, CLS filter, matching, allocation) and `filter_s` (the CLS
        search alone).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: one of {METHODS}")
    t0 = time.perf_counter()
    filter_s = 0.0
    if method == "baseline":
        q_desc = node_descriptors(pair_model, query)
        ids = torch.arange(len(store))
        cos = None
    else:
        if retrieval_model is None:
            raise ValueError(f"method {method!r} needs a retrieval model and CLS")
        q_desc, q_cls = encode_query(pair_model, query, retrieval_model)
        t1 = time.perf_counter()
        cos, ids = store.search(q_cls, k)
        filter_s = time.perf_counter() - t1
        cos, ids = cos[0], ids[0]
    device = q_desc[0].device
    db = store.graphs(ids, device=str(device))
    cand = torch.arange(len(db), device=db.desc.device)
    s = match_scores(pair_model, query, db, cand, allocator, params, query_desc=q_desc)
    if method == "weighted":  # cos: the CLS filter's, set for direct and weighted
        s = cos.to(s.device) * s
    j = int(s.argmax()) if s.numel() else -1
    return {
        "best": int(ids[j]) if j >= 0 else -1,
        "name": db.names[j] if j >= 0 else None,
        "candidates": ids,
        "scores": s,
        "time_s": time.perf_counter() - t0,
        "filter_s": filter_s,
    }
