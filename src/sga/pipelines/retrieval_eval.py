"""Scene-graph retrieval: CLS descriptors, Recall@K and rerank by node matching.

Q: queries, T: database graphs, K: candidates kept by the CLS filter, M/N: nodes of
the query/a database graph, D: descriptor width.

The paper's Section "Global scene embeddings" and Tables 6-7: a query (frame) graph
is looked up in a database of scan graphs by the cosine of their CLS embeddings
(:func:`recall_at_k`); the Top-K candidates are then matched node-to-node with the
alignment model and reranked by the summed match probability
``sum_{(i,j) in M} P[i, j]`` (direct) or by ``cos(CLS_q, CLS_t) * sum P`` (weighted,
paper eq. "reranking"); the *baseline* matches the query against every graph.

The stores and the rerank are :mod:`sga.index`; ``python -m sga.evaluate_retrieval`` is
the command around these functions.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch_geometric.data import Data

from sga.checkpoint import (
    build_components,
    load_weights,
    model_config,
    probe_fit,
    read_checkpoint,
    state_dict,
)
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.graph import side_graphs
from sga.data.scene_ids import database_rows, scene_ids
from sga.index import Database, build_database, rerank
from sga.index.reranking import Method
from sga.metrics.retrieval import recall_at_k
from sga.models.retrieval_model import SceneRetrievalModel
from sga.pipelines.aligner import Aligner


def load_retrieval_model(
    ckpt_path: str | os.PathLike, map_location: str = "cpu"
) -> SceneRetrievalModel:
    """Load a RetrievalModule checkpoint of `sga.fit` through :mod:`sga.checkpoint`
    (weights_only, registry-only classes).

    Raises:
        CheckpointError: naming the file and field.
    """
    path = str(ckpt_path)
    ckpt = read_checkpoint(path, map_location)
    cfg = model_config(ckpt, "sga_retrieval_config", path)
    state = state_dict(ckpt, path)
    probe_fit(lambda: build_retrieval_model(cfg, source=path), state, path)
    model = build_retrieval_model(cfg, source=path)
    load_weights(model, state, path)
    return model.eval()


def build_retrieval_model(
    cfg: dict[str, Any], source: str | None = None
) -> SceneRetrievalModel:
    """An (untrained) SceneRetrievalModel from `{"encoder": ..., "embedding": ...,
    "data": {...}}` class_path dicts (the checkpoint's `sga_retrieval_config`),
    built from sga's registry only (:func:`sga.config.instantiate`)."""
    parts, _ = build_components(
        cfg, ("encoder", "embedding"), source, "sga_retrieval_config"
    )
    return SceneRetrievalModel(parts["encoder"], parts["embedding"])


def share_encoder(pair_model: nn.Module, retrieval_model: SceneRetrievalModel) -> bool:
    """Let the CLS model use the alignment encoder when their weights are equal.

    True (and `retrieval_model.encoder` replaced) when the two encoders have the
    same architecture and identical weights, e.g. a RetrievalModule trained with
    ``init_from`` + ``freeze_encoder``: a query is then encoded once, for both
    its CLS and its node matching (the paper's CLS token "in the encoder").
    """
    a, b = pair_model.encoder, retrieval_model.encoder
    if a is b:
        return True
    sa, sb = a.state_dict(), b.state_dict()
    if type(a) is not type(b) or sa.keys() != sb.keys():
        return False
    if all(sa[k].shape == sb[k].shape and torch.equal(sa[k], sb[k]) for k in sa):
        retrieval_model.encoder = a
        return True
    return False


def load_retrieval_for(
    ckpt_path: str | os.PathLike, pair_model: nn.Module
) -> SceneRetrievalModel:
    """:func:`load_retrieval_model`, sharing `pair_model`'s encoder when their
    weights agree (:func:`share_encoder`: one encoder pass per query)."""
    model = load_retrieval_model(ckpt_path)
    share_encoder(pair_model, model)
    return model


@torch.no_grad()
def evaluate(
    pair_model: nn.Module,
    retrieval_model: SceneRetrievalModel,
    queries: Sequence[Data],
    targets: Tensor,
    db: Database,
    recall_ks: Sequence[int] = (1, 5, 10, 20),
    rerank_ks: Sequence[int] = (5, 10, 20),
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
    baseline: bool = True,
) -> dict[str, Any]:
    """Recall@K of the CLS descriptors and Recall@1 + time of every rerank method.

    Returns:
        `{"recall": {K: r}, "rerank": [{"method", "k", "recall@1", "ms_per_query",
        "ms_per_query_median"}, ...], "queries": Q, "database": T}`.
    """
    q_cls = retrieval_model.embed_graphs(list(queries)) if queries else None
    recall = (
        recall_at_k(q_cls, db.cls, targets, recall_ks)
        if q_cls is not None and db.cls is not None
        else {int(k): 0.0 for k in recall_ks}
    )
    runs: list[tuple[Method, int | None]] = [("baseline", None)] if baseline else []
    runs += [(m, k) for m in ("direct", "weighted") for k in rerank_ks]
    rows = []
    for method, k in runs:
        hits, times = [], []
        for q, t in zip(queries, targets.tolist()):
            r = rerank(
                pair_model,
                q,
                db,
                method,
                k or len(db),
                retrieval_model=retrieval_model,
                allocator=allocator,
                params=params,
            )
            hits.append(r["best"] == t and t >= 0)
            times.append(r["time_s"])
        rows.append(
            {
                "method": method,
                "k": k,
                "recall@1": sum(hits) / max(len(hits), 1),
                "ms_per_query": 1e3 * sum(times) / max(len(times), 1),
                "ms_per_query_median": 1e3 * statistics.median(times) if times else 0.0,
            }
        )
    return {
        "recall": recall,
        "rerank": rows,
        "queries": len(queries),
        "database": len(db),
    }


def collect(
    loaders: Sequence[Any],
    level: Literal["scan", "room"] = "room",
    max_queries: int | None = None,
) -> tuple[list[Data], Tensor, list[Data], list[str]]:
    """Queries (graph 0 of every F2S pair) and database (graph 1, one per scene,
    see :func:`database_rows`) of some GraphPair loaders.

    With ``level="room"`` a frame is correct on its room's entry whichever scan
    its pair used (self and cross pairs of one frame agree); with "scan" only on
    its pair's own scan graph.

    Returns:
        `(queries, targets [Q], db_graphs, db_names)`.
    """
    g0s: list[Data] = []
    g1s: list[Data] = []
    names: list[str] = []
    for loader in loaders:
        for batch in loader:
            tasks = list(batch.task) if hasattr(batch, "task") else []
            g0, g1 = side_graphs(batch, 0), side_graphs(batch, 1)
            for i, name in enumerate(batch.scene1):
                if tasks and tasks[i] != "f2s":
                    continue
                g0s.append(g0[i])
                g1s.append(g1[i])
                names.append(name)
    rows, target = database_rows(scene_ids(names, "scan"), scene_ids(names, level))
    n = len(g0s) if max_queries is None else min(max_queries, len(g0s))
    return (
        g0s[:n],
        target[:n],
        [g1s[r] for r in rows.tolist()],
        [names[r] for r in rows.tolist()],
    )


def run_retrieval(
    align_ckpts: Sequence[str],
    retrieval_ckpts: Sequence[str],
    names: Sequence[str],
    data_root: str | None = None,
    synth_preset: str = "default",
    cache_dir: str | None = None,
    split: Literal["validation", "test"] = "test",
    groups: Sequence[str] | None = None,
    ks: Sequence[int] = (5, 10, 20),
    allocator: str = "mcf",
    level: Literal["room", "scan"] = "room",
    max_queries: int | None = None,
    baseline: bool = True,
    device: str = "cpu",
) -> dict[str, Any]:
    """Tables 6 and 7 for pairs of (alignment, retrieval) checkpoints.

    For each pair: the F2S frames of `split` (the `groups`, all by default) query
    a database of their scan graphs (one per room or per scan, `level`); the
    result of :func:`evaluate` gains the checkpoints, the index time and the
    settings. Returns ``{name: result}``.

    Raises:
        DataError: unreadable or untrusted checkpoints or data.
    """
    results: dict[str, Any] = {}
    results: dict[str, Any] = {}
    for name, a_path, r_path in zip(names, align_ckpts, retrieval_ckpts):
        aligner = Aligner.load(a_path, map_location=device)
        pair_model = aligner.model.to(device).eval()
        retr = load_retrieval_model(r_path, map_location=device).to(device)
        shared = share_encoder(pair_model, retr)
        vl_dim, text_dim = aligner.dims
        dm = ScanNetSGDataModule(
            root=data_root,
            task="f2s",
            batch_size=64,
            k=aligner.k,
            max_dist=aligner.max_dist,
            vl_dim=vl_dim,
            text_dim=text_dim,
            cache_dir=cache_dir,
            synth_preset=synth_preset,
        )
        dm.prepare_data()
        dm.setup("test")
        split_loaders = dm.test_dataloader() if split == "test" else dm.val_dataloader()
        names_of_split = dm.group_names(split)
        loaders = [
            ld
            for ld, g in zip(split_loaders, names_of_split)
            if groups is None or g in groups
        ]
        queries, targets, db_graphs, db_names = collect(loaders, level, max_queries)
        t0 = time.perf_counter()
        db = build_database(pair_model, db_graphs, retr, db_names)
        index_s = time.perf_counter() - t0
        params = dict(aligner.allocators.get(allocator, {}))
        res = evaluate(
            pair_model,
            retr,
            queries,
            targets,
            db,
            rerank_ks=ks,
            allocator=allocator,
            params=params,
            baseline=baseline,
        )
        res.update(
            align_ckpt=str(a_path),
            retrieval_ckpt=str(r_path),
            index_s=index_s,
            allocator=allocator,
            split=split,
            level=level,
            shared_encoder=shared,
            groups=[g for g in names_of_split if groups is None or g in groups],
        )
        results[name] = res
    return results
