"""Scene-graph retrieval: CLS descriptors, Recall@K and rerank by node matching.

Q: queries, T: database graphs, K: candidates kept by the CLS filter, M/N: nodes of
the query/a database graph, D: descriptor width.

The paper's Section "Global scene embeddings" and Tables 7-8: a query (frame) graph
is looked up in a database of scan graphs by the cosine of their CLS embeddings
(:func:`recall_at_k`); the Top-K candidates are then matched node-to-node with the
alignment model and reranked by the summed match probability
``sum_{(i,j) in M} P[i, j]`` (direct) or by ``cos(CLS_q, CLS_t) * sum P`` (weighted,
paper eq. "reranking"); the *baseline* matches the query against every graph.

Plain torch (no Lightning): ``python -m sga.retrieval --align-ckpt A
--retrieval-ckpt R --out DIR`` writes ``retrieval.md`` and ``retrieval.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from sga.allocators import allocate
from sga.data.io import atomic_write, write_json
from sga.data.pair import to_dense
from sga.models.pair import dense_prior_features, uses_prior

Graph = dict[str, Tensor]  # pos [n, 3], vl, text, size, edge_index [2, e]
Method = Literal["baseline", "direct", "weighted"]
GRAPH_KEYS = ("pos", "vl", "text", "size", "edge_index")


# -- Recall@K -----------------------------------------------------------------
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


# -- scene ids ------------------------------------------------------------------
_SCAN = re.compile(r"^scene(\d{4})_(\d{2})$")


def room_of(scene: str) -> str:
    """The room of a ScanNet scan name: "scene0000_01" -> "scene0000"."""
    head, sep, tail = scene.rpartition("_")
    return head if sep and tail.isdigit() else scene


def scene_ids(names: Sequence[str], level: Literal["scan", "room"] = "scan") -> Tensor:
    """Integer ids `[B]` of scene names (equal names <-> equal ids).

    ScanNet names keep their order: "sceneRRRR_SS" -> RRRR * 100 + SS (scan) or
    RRRR (room), so the smallest scan id of a room is its `_00` scan. Other names
    get a hash >= 2**40 (stable across processes and runs, so DDP can gather them).
    With ``level="room"`` every scan of a room gets the room's id.
    """
    out = []
    for n in names:
        m = _SCAN.match(n)
        if m is not None:
            room, scan = int(m[1]), int(m[2])
            out.append(room if level == "room" else room * 100 + scan)
            continue
        key = room_of(n) if level == "room" else n
        h = int.from_bytes(hashlib.sha1(key.encode()).digest()[:7], "little")
        out.append(2**40 + h)
    return torch.tensor(out, dtype=torch.long)


def database_rows(scan: Tensor, key: Tensor) -> tuple[Tensor, Tensor]:
    """Which pairs give the database, one entry per scene `key`.

    Each key (a scan, or a room with ``level="room"``) is represented by the graph
    of its smallest scan id (a room by its `_00` scan), taken from the first pair
    that holds it, so there is exactly one correct entry per query, as in the
    paper ("each scene's graph is one entry of the database").

    Args:
        scan: `[P]` scan ids of the pairs' graph 1 (:func:`scene_ids`, "scan").
        key: `[P]` scene ids at the retrieval level.

    Returns:
        `rows` `[T]` (pair index of each database entry) and `target` `[P]` (the
        database entry of each pair's query).
    """
    keys, target = torch.unique(key, return_inverse=True)
    t, p = keys.numel(), key.numel()
    big = torch.full((t,), torch.iinfo(torch.long).max, device=key.device)
    rep = big.scatter_reduce(0, target, scan, "amin")  # [T] representative scan
    idx = torch.arange(p, device=key.device)
    cand = torch.where(scan == rep[target], idx, p)
    rows = torch.full((t,), p, device=key.device).scatter_reduce(
        0, target, cand, "amin"
    )
    return rows, target


# -- the CLS model ----------------------------------------------------------------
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
    ) -> Tensor:
        """L2-normalised CLS `[B, D]` of a flat batch of graphs.

        Args:
            pos: `[sum n, 3]`; edge_index `[2, E]`; index: graph of each node
                `[sum n]`; ptr: node offsets `[B+1]`; vl/text/size per node.
        """
        desc = self.encoder(pos, edge_index, vl=vl, text=text, size=size)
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
        )

    def embed_graphs(self, graphs: Sequence[Graph]) -> Tensor:
        """CLS `[len(graphs), D]` of loose graphs, in one batch."""
        flat = _flatten(graphs, next(self.parameters()).device)
        return self(
            flat["pos"],
            flat["edge_index"],
            flat["index"],
            flat["ptr"],
            vl=flat.get("vl"),
            text=flat.get("text"),
            size=flat.get("size"),
        )


def _flatten(graphs: Sequence[Graph], device: torch.device | str = "cpu") -> Graph:
    """Concatenate loose graphs into one flat batch (edge indices offset)."""
    counts = torch.tensor([g["pos"].shape[0] for g in graphs], dtype=torch.long)
    ptr = torch.zeros(len(graphs) + 1, dtype=torch.long)
    ptr[1:] = counts.cumsum(0)
    out: Graph = {
        "ptr": ptr.to(device),
        "index": torch.repeat_interleave(torch.arange(len(graphs)), counts).to(device),
        "edge_index": torch.cat(
            [g["edge_index"].long() + int(ptr[i]) for i, g in enumerate(graphs)]
            or [torch.zeros(2, 0, dtype=torch.long)],
            dim=1,
        ).to(device),
    }
    for key in ("pos", "vl", "text", "size"):
        if graphs and graphs[0].get(key) is not None:
            out[key] = torch.cat([g[key].float() for g in graphs]).to(device)
    return out


def graphs_of_batch(batch: Any, side: int | str) -> list[Graph]:
    """Split graph 0 or 1 of every pair of a GraphPair batch into loose graphs."""
    s = str(side)
    ptr = batch[f"pos{s}_ptr"].tolist()
    index = batch[f"pos{s}_batch"]
    ei = batch[f"edge_index{s}"]
    owner = index[ei[1]] if ei.numel() else ei.new_zeros(0)
    out: list[Graph] = []
    for b in range(len(ptr) - 1):
        a, z = ptr[b], ptr[b + 1]
        g: Graph = {"edge_index": ei[:, owner == b] - a}
        for key in ("pos", "vl", "text", "size"):
            x = batch.get(f"{key}{s}")
            if x is not None:
                g[key] = x[a:z]
        out.append(g)
    return out


def load_retrieval_model(
    ckpt_path: str | os.PathLike, map_location: str = "cpu"
) -> SceneRetrievalModel:
    """Load a RetrievalModule checkpoint of `sga.fit` through :mod:`sga.checkpoint`
    (weights_only, registry-only classes).

    Raises:
        CheckpointError: naming the file and field.
    """
    from sga.checkpoint import load_weights, model_config, read_checkpoint, state_dict

    path = str(ckpt_path)
    ckpt = read_checkpoint(path, map_location)
    cfg = model_config(ckpt, "sga_retrieval_config", path)
    model = build_retrieval_model(cfg, source=path)
    load_weights(model, state_dict(ckpt, path), path)
    return model.eval()


def build_retrieval_model(
    cfg: dict[str, Any], source: str | None = None
) -> SceneRetrievalModel:
    """An (untrained) SceneRetrievalModel from `{"encoder": ..., "embedding": ...,
    "data": {...}}` class_path dicts (the checkpoint's `sga_retrieval_config`),
    built from sga's registry only (:func:`sga.config.instantiate`)."""
    from sga.checkpoint import build_components

    parts, _ = build_components(
        cfg, ("encoder", "embedding"), source, "sga_retrieval_config"
    )
    return SceneRetrievalModel(parts["encoder"], parts["embedding"])


# -- database and reranking --------------------------------------------------------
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
        flat = _flatten(chunk, device)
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
    flat_q = _flatten([query], device)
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
    """Retrieve the database graph of one query (paper Table 8).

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
    q_desc = _encode(pair_model.encoder, _flatten([query], device))
    if method == "baseline":
        cand = torch.arange(len(db), device=device)
        cos = None
    elif method in ("direct", "weighted"):
        if retrieval_model is None or db.cls is None:
            raise ValueError(f"method {method!r} needs a retrieval model and CLS")
        if getattr(retrieval_model, "encoder", None) is pair_model.encoder:  # reuse
            q_cls = retrieval_model.embedding(q_desc[0], q_desc[2])[0]
        else:
            q_cls = retrieval_model.embed_graphs([query])[0]  # [Dc]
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


# -- evaluation ------------------------------------------------------------------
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


def tables_markdown(results: dict[str, dict[str, Any]]) -> str:
    """Paper-style Tables 7 (Recall@K of CLS) and 8 (rerank Recall@1 and time)."""
    lines = ["## Retrieval accuracy of the global scene descriptors (Table 7)", ""]
    ks = sorted({k for r in results.values() for k in r["recall"]})
    lines.append("| Method | " + " | ".join(f"Recall@{k}" for k in ks) + " |")
    lines.append("|---|" + "---|" * len(ks))
    for name, r in results.items():
        vals = " | ".join(f"{r['recall'][k]:.2f}" for k in ks)
        lines.append(f"| {name} | {vals} |")
    lines += [
        "",
        "## Correct scene graph retrieval and time per query (Table 8)",
        "",
        "| Method | Recall@1 | Time (s) |",
        "|---|---|---|",
    ]
    for name, r in results.items():
        best = max((row["recall@1"] for row in r["rerank"]), default=None)
        for row in r["rerank"]:
            label = (
                f"{name} + baseline"
                if row["method"] == "baseline"
                else f"{name} + Top {row['k']} + {row['method']} rerank"
            )
            val = f"{row['recall@1']:.2f}"
            if row["recall@1"] == best:
                val = f"**{val}**"
            lines.append(f"| {label} | {val} | {row['ms_per_query'] / 1e3:.3f} |")
    first = next(iter(results.values()), None)
    if first is not None:
        lines += [
            "",
            f"{first['queries']} queries, database of {first['database']} scan graphs.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """`python -m sga.retrieval`: Tables 7 and 8 for trained checkpoints."""
    ap = argparse.ArgumentParser(prog="python -m sga.retrieval", description=__doc__)
    ap.add_argument("--align-ckpt", nargs="+", required=True, help="AlignmentModule")
    ap.add_argument(
        "--retrieval-ckpt",
        nargs="+",
        required=True,
        help="RetrievalModule checkpoints (one, or one per --align-ckpt)",
    )
    ap.add_argument("--names", nargs="+", help="a method name per --align-ckpt")
    ap.add_argument("--data-root", default=None, help="default: synthetic data")
    ap.add_argument("--synth-preset", default="default")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--split", default="test", choices=["validation", "test"])
    ap.add_argument(
        "--groups",
        nargs="+",
        default=None,
        help="F2S groups to take queries from (default: all F2S groups)",
    )
    ap.add_argument("--ks", nargs="+", type=int, default=[5, 10, 20])
    ap.add_argument("--allocator", default="mcf", choices=["mcf", "mnn"])
    ap.add_argument(
        "--level",
        default="room",
        choices=["room", "scan"],
        help="room: one database graph per room (its _00 scan), a frame is correct "
        "on its room; scan: every scan graph, correct only on the pair's own scan",
    )
    ap.add_argument("--max-queries", type=int, default=None)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    from sga.aligner import Aligner
    from sga.data.datamodule import ScanNetSGDataModule

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    r_ckpts = args.retrieval_ckpt
    if len(r_ckpts) == 1:
        r_ckpts = r_ckpts * len(args.align_ckpt)
    if len(r_ckpts) != len(args.align_ckpt):
        ap.error("give one --retrieval-ckpt or one per --align-ckpt")
    names = args.names or [Path(p).stem for p in args.align_ckpt]
    results: dict[str, Any] = {}
    for name, a_path, r_path in zip(names, args.align_ckpt, r_ckpts):
        aligner = Aligner.load(a_path, map_location=args.device)
        pair_model = aligner.model.to(args.device).eval()
        retr = load_retrieval_model(r_path, map_location=args.device).to(args.device)
        shared = share_encoder(pair_model, retr)
        vl_dim, text_dim = aligner.dims
        dm = ScanNetSGDataModule(
            root=args.data_root,
            task="f2s",
            batch_size=64,
            k=aligner.k,
            max_dist=aligner.max_dist,
            vl_dim=vl_dim,
            text_dim=text_dim,
            cache_dir=args.cache_dir,
            synth_preset=args.synth_preset,
        )
        dm.prepare_data()
        dm.setup("test")
        split_loaders = (
            dm.test_dataloader() if args.split == "test" else dm.val_dataloader()
        )
        groups = dm.group_names(args.split)
        loaders = [
            ld
            for ld, g in zip(split_loaders, groups)
            if args.groups is None or g in args.groups
        ]
        queries, targets, db_graphs, db_names = collect(
            loaders, args.level, args.max_queries
        )
        t0 = time.perf_counter()
        db = build_database(pair_model, db_graphs, retr, db_names)
        index_s = time.perf_counter() - t0
        params = {"threshold": aligner.mnn_threshold} if args.allocator == "mnn" else {}
        res = evaluate(
            pair_model,
            retr,
            queries,
            targets,
            db,
            rerank_ks=args.ks,
            allocator=args.allocator,
            params=params,
            baseline=not args.no_baseline,
        )
        res.update(
            align_ckpt=str(a_path),
            retrieval_ckpt=str(r_path),
            index_s=index_s,
            allocator=args.allocator,
            split=args.split,
            level=args.level,
            shared_encoder=shared,
            groups=[g for g in groups if args.groups is None or g in args.groups],
        )
        results[name] = res
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = tables_markdown(results)
    with atomic_write(out / "retrieval.md", "w") as f:
        f.write(md)
    cmd = sys.argv[1:] if argv is None else list(argv)
    doc = {"command": "python -m sga.retrieval " + " ".join(cmd), "results": results}
    write_json(out / "retrieval.json", doc)
    print(md)
    print(f"wrote {out / 'retrieval.md'} and {out / 'retrieval.json'}")
    return results


if __name__ == "__main__":
    main()
