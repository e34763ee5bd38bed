"""Scene-graph retrieval: CLS descriptors, Recall@K and rerank by node matching.

Q: queries, T: database graphs, K: candidates kept by the CLS filter, M/N: nodes of
the query/a database graph, D: descriptor width.

The paper's Section "Global scene embeddings" and Tables 6-7: a query (frame) graph
is looked up in a database of scan graphs by the cosine of their CLS embeddings
(:func:`recall_at_k`); the Top-K candidates are then matched node-to-node with the
alignment model and reranked by the summed match probability
``sum_{(i,j) in M} P[i, j]`` (direct) or by ``cos(CLS_q, CLS_t) * sum P`` (weighted,
paper eq. "reranking"); the *baseline* matches the query against every graph.

Library functions; ``python -m sga.retrieval`` is the command around them.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from torch import Tensor, nn

from sga.allocators import allocate
from sga.checkpoint import (
    build_components,
    load_weights,
    model_config,
    probe_fit,
    read_checkpoint,
    state_dict,
)
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.pair import to_dense
from sga.data.scene_ids import database_rows, scene_ids
from sga.metrics.retrieval import recall_at_k
from sga.models.pair import dense_prior_features, uses_prior
from sga.models.retrieval import (
    Graph,
    SceneRetrievalModel,
    flatten_graphs,
    graphs_of_batch,
)
from sga.pipelines.aligner import Aligner

Method = Literal["baseline", "direct", "weighted"]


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


@dataclass
class Database:
    """Scan graphs indexed once: node descriptors of the alignment encoder + CLS.

    Attributes:
        pos: `[T, N, 3]` node positions (padded).
        desc: `[T, N, D]` node descriptors of the alignment model's encoder.
        mask: `[T, N]` bool, True = real node.
        cls: `[T, Dc]` L2-normalised CLS descriptors (None without a CLS model).
        names: scene name of each entry.
        feat: `[T, N, Dv+Dt]` features of the matcher's zero-shot prior (None
            when the matcher takes no prior); with 256 + 384 wide features this
            is more memory than `desc`.
    """

    pos: Tensor
    desc: Tensor
    mask: Tensor
    cls: Tensor | None
    names: list[str] = field(default_factory=list)
    feat: Tensor | None = None

    def __len__(self) -> int:
        return self.pos.shape[0]


def _encode(encoder: nn.Module, flat: Graph) -> tuple[Tensor, Tensor, Tensor]:
    """Dense descriptors `[B, n, D]`, positions `[B, n, 3]` and mask `[B, n]`."""
    desc = encoder(
        flat["pos"],
        flat["edge_index"],
        vl=flat.get("vl"),
        text=flat.get("text"),
        size=flat.get("size"),
    )
    d, mask = to_dense(desc, flat["index"], flat["ptr"])
    p, _ = to_dense(flat["pos"], flat["index"], flat["ptr"])
    return d, p, mask


def _prior_feats(pair_model: nn.Module, flat: Graph) -> Tensor | None:
    """Dense zero-shot prior features `[B, n, Dv+Dt]` (None: the matcher takes none)."""
    if not uses_prior(pair_model.matcher):
        return None
    return dense_prior_features(
        pair_model.encoder, flat.get("vl"), flat.get("text"), flat["index"], flat["ptr"]
    )


@torch.no_grad()
def build_database(
    pair_model: nn.Module,
    graphs: Sequence[Graph],
    retrieval_model: SceneRetrievalModel | None = None,
    names: Sequence[str] | None = None,
    batch_size: int = 64,
) -> Database:
    """Index scan graphs: encode their nodes (and CLS) once, offline.

    Args:
        pair_model: a :class:`sga.lit.PairModel` (its encoder is used here, its
            matcher at query time).
        graphs: the database graphs.
        retrieval_model: the CLS model (None: only the baseline can run).
        names: a name per graph.
        batch_size: graphs per encoder call.
    """
    device = next(pair_model.parameters()).device
    descs, poss, masks, clss, feats = [], [], [], [], []
    for a in range(0, len(graphs), batch_size):
        chunk = graphs[a : a + batch_size]
        flat = flatten_graphs(chunk, device)
        d, p, m = _encode(pair_model.encoder, flat)
        f = _prior_feats(pair_model, flat)
        if f is not None:
            feats.append(f)
        descs.append(d)
        poss.append(p)
        masks.append(m)
        if getattr(retrieval_model, "encoder", None) is pair_model.encoder:
            clss.append(retrieval_model.embedding(d, m))
        elif retrieval_model is not None:
            clss.append(retrieval_model.embed_graphs(chunk))
    n = max((d.shape[1] for d in descs), default=0)

    def pad(xs: list[Tensor], fill: float | bool = 0.0) -> Tensor:
        return torch.cat(
            [
                nn.functional.pad(x, (0, 0, 0, n - x.shape[1]), value=fill)
                if x.dim() == 3
                else nn.functional.pad(x, (0, n - x.shape[1]), value=fill)
                for x in xs
            ]
        )

    dim = getattr(pair_model.encoder, "out_dim", 0)
    return Database(
        pos=pad(poss) if poss else torch.zeros(0, 0, 3, device=device),
        desc=pad(descs) if descs else torch.zeros(0, 0, dim, device=device),
        mask=pad(masks, False) if masks else torch.zeros(0, 0, dtype=torch.bool),
        cls=torch.cat(clss) if clss else None,
        names=list(names)
        if names is not None
        else [str(i) for i in range(len(graphs))],
        feat=pad(feats) if feats else None,
    )


@torch.no_grad()
def match_scores(
    pair_model: nn.Module,
    query: Graph,
    db: Database,
    candidates: Tensor,
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
    query_desc: tuple[Tensor, Tensor, Tensor] | None = None,
    chunk: int = 128,
) -> Tensor:
    """Summed match probability `[K]`: ``sum_{(i,j) in M} P[i, j]`` per candidate.

    The query is matched against all candidates in one batch (the query's
    descriptors repeated K times, each candidate padded to the largest of them);
    `chunk` bounds the batch for the match-all baseline.

    Args:
        pair_model: :class:`sga.lit.PairModel` (encoder + matcher).
        query: the query graph.
        db: the indexed database.
        candidates: `[K]` long database indices.
        allocator: "mcf" or "mnn"; `params` are its keyword arguments.
        query_desc: the query's `(desc [1, M, D], pos [1, M, 3], mask [1, M])` if
            already encoded.
    """
    params = dict(params or {})
    device = db.desc.device
    flat_q = flatten_graphs([query], device)
    if query_desc is None:
        query_desc = _encode(pair_model.encoder, flat_q)
    d0, p0, m0 = query_desc
    f0 = _prior_feats(pair_model, flat_q)
    if f0 is not None and db.feat is None and candidates.numel():
        raise ValueError("the matcher takes a zero-shot prior: rebuild the database")
    out = []
    for a in range(0, candidates.numel(), chunk):
        idx = candidates[a : a + chunk].to(device)
        k = idx.numel()
        m1 = db.mask[idx]
        n = int(m1.sum(1).max()) if k else 0
        m1 = m1[:, :n]
        d1, p1 = db.desc[idx, :n], db.pos[idx, :n]
        kwargs: dict[str, Tensor] = {}
        if f0 is not None:
            kwargs["prior"] = f0 @ db.feat[idx, :n].transpose(1, 2)  # [K, M, n]
        res = pair_model.matcher(
            d0.expand(k, -1, -1),
            d1,
            p0.expand(k, -1, -1),
            p1,
            m0.expand(k, -1),
            m1,
            **kwargs,
        )
        scores = res["log_assignment"].exp()  # [K, M+1, N+1]
        pred = allocate(
            allocator, scores, p0.expand(k, -1, -1), p1, m0.expand(k, -1), m1, **params
        )  # [K, M]
        p = scores[:, :-1, :-1].gather(2, pred.clamp(min=0).unsqueeze(-1)).squeeze(-1)
        out.append((p * (pred >= 0)).sum(1))
    return torch.cat(out) if out else torch.zeros(0, device=device)


@torch.no_grad()
def encode_query(
    pair_model: nn.Module, query: Graph, retrieval_model: SceneRetrievalModel
) -> tuple[tuple[Tensor, Tensor, Tensor], Tensor]:
    """The query's dense `(desc [1, M, D], pos [1, M, 3], mask [1, M])` from the
    alignment encoder and its CLS `[1, Dc]`; a retrieval model that shares the
    alignment encoder reuses the descriptors (one encoder pass)."""
    device = next(pair_model.parameters()).device
    q_desc = _encode(pair_model.encoder, flatten_graphs([query], device))
    if getattr(retrieval_model, "encoder", None) is pair_model.encoder:
        return q_desc, retrieval_model.embedding(q_desc[0], q_desc[2])
    return q_desc, retrieval_model.embed_graphs([query])


@torch.no_grad()
def rerank(
    pair_model: nn.Module,
    query: Graph,
    db: Database,
    method: Method = "weighted",
    k: int = 10,
    retrieval_model: SceneRetrievalModel | None = None,
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Retrieve the database graph of one query (paper Table 7).

    Methods:
        "baseline": match the query against every database graph and take the
            one with the highest ``sum_{(i,j) in M} P[i, j]``.
        "direct": keep the Top-`k` graphs by CLS cosine, rerank them by that sum.
        "weighted": Top-`k` by CLS cosine, rerank by
            ``s_tq = cos(CLS_q, CLS_t) * sum_{(i,j) in M} P[i, j]``.

    Returns:
        `best` (database index of the chosen graph), `candidates` `[K]` (in CLS
        order; all graphs for the baseline), `scores` `[K]` (the rerank score of
        each candidate) and `time_s` (wall time of this query: encoding, CLS
        filter, matching, allocation; the database was indexed beforehand).
    """
    t0 = time.perf_counter()
    device = db.desc.device
    if method == "baseline":
        q_desc = _encode(pair_model.encoder, flatten_graphs([query], device))
        cand = torch.arange(len(db), device=device)
        cos = None
    elif method in ("direct", "weighted"):
        if retrieval_model is None or db.cls is None:
            raise ValueError(f"method {method!r} needs a retrieval model and CLS")
        q_desc, q_cls = encode_query(pair_model, query, retrieval_model)
        q_cls = q_cls[0]  # [Dc]
        sim = db.cls @ q_cls  # [T] (both L2-normalised)
        kk = min(k, len(db))
        order = torch.sort(sim, descending=True, stable=True).indices[:kk]
        cand, cos = order, sim[order]
    else:
        raise ValueError(f"unknown method {method!r}")
    s = match_scores(pair_model, query, db, cand, allocator, params, query_desc=q_desc)
    if method == "weighted":
        s = cos * s
    best = int(cand[int(s.argmax())]) if s.numel() else -1
    return {
        "best": best,
        "candidates": cand,
        "scores": s,
        "time_s": time.perf_counter() - t0,
    }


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


@torch.no_grad()
def evaluate(
    pair_model: nn.Module,
    retrieval_model: SceneRetrievalModel,
    queries: Sequence[Graph],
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
) -> tuple[list[Graph], Tensor, list[Graph], list[str]]:
    """Queries (graph 0 of every F2S pair) and database (graph 1, one per scene,
    see :func:`database_rows`) of some GraphPair loaders.

    With ``level="room"`` a frame is correct on its room's entry whichever scan
    its pair used (self and cross pairs of one frame agree); with "scan" only on
    its pair's own scan graph.

    Returns:
        `(queries, targets [Q], db_graphs, db_names)`.
    """
    g0s: list[Graph] = []
    g1s: list[Graph] = []
    names: list[str] = []
    for loader in loaders:
        for batch in loader:
            tasks = list(batch.task) if hasattr(batch, "task") else []
            g0, g1 = graphs_of_batch(batch, 0), graphs_of_batch(batch, 1)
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
