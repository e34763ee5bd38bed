"""Scene graphs encoded once for retrieval, in memory: node descriptors of the
alignment encoder, positions, prior features and CLS; and the summed match
probability of a query against candidates.

T: database graphs, K: candidates, M/N: nodes of the query/a database graph,
D: descriptor width, Dc: CLS width.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from torch_geometric.data import Data

from sga.allocators import allocate
from sga.data.graph import batch_graphs, node_masks
from sga.data.pair import to_dense
from sga.data.scene_graph import MODALITIES
from sga.models.pair_model import dense_prior_features, masked_prior, uses_prior
from sga.models.retrieval_model import SceneRetrievalModel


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

    def search(self, query: Tensor, k: int) -> tuple[Tensor, Tensor]:
        """CLS cosine `[1, K]` and ids `[1, K]` of the Top-`k` graphs of one query
        CLS `[1, Dc]` (exact, ties in database order): what
        :meth:`sga.index.SceneIndex.search` answers from disk."""
        if self.cls is None:
            raise ValueError("a CLS search needs a database built with a CLS model")
        sim = self.cls @ query.reshape(-1)  # [T] (both L2-normalised)
        order = torch.sort(sim, descending=True, stable=True).indices[:k]
        return sim[order][None], order[None]

    def graphs(self, ids: Tensor, device: str | None = None) -> Database:
        """The graphs `ids` `[K]` as a database of their own (this one when
        `ids` are all graphs in order)."""
        ids = torch.as_tensor(ids, dtype=torch.long, device=self.pos.device)
        if ids.numel() == len(self) and bool(
            (ids == torch.arange(len(self), device=ids.device)).all()
        ):
            return self
        return Database(
            pos=self.pos[ids],
            desc=self.desc[ids],
            mask=self.mask[ids],
            cls=None if self.cls is None else self.cls[ids],
            names=[self.names[int(i)] for i in ids],
            feat=None if self.feat is None else self.feat[ids],
        )


def _encode(encoder: nn.Module, flat: Data) -> tuple[Tensor, Tensor, Tensor]:
    """Dense descriptors `[B, n, D]`, positions `[B, n, 3]` and mask `[B, n]`."""
    desc = encoder(
        flat["pos"],
        flat["edge_index"],
        vl=flat.get("vl"),
        text=flat.get("text"),
        size=flat.get("size"),
        **node_masks(flat),
    )
    d, mask = to_dense(desc, flat["batch"], flat["ptr"])
    p, _ = to_dense(flat["pos"], flat["batch"], flat["ptr"])
    return d, p, mask


def _prior_feats(pair_model: nn.Module, flat: Data) -> Tensor | None:
    """Dense zero-shot prior features `[B, n, Dv+Dt]` (None: the matcher takes none)."""
    if not uses_prior(pair_model.matcher):
        return None
    return dense_prior_features(
        pair_model.encoder, flat.get("vl"), flat.get("text"), flat["batch"], flat["ptr"]
    )


def stored_prior(encoder: nn.Module, feat0: Tensor, feat1: Tensor) -> Tensor:
    """The zero-shot prior `[K, M, n]` of a query's prior features `[1, M, F]`
    against candidates' `[K, n, F]` (:func:`_prior_feats`, one block per
    modality), as :class:`~sga.models.PairModel` computes it: per node pair,
    the mean cosine of the modalities both nodes carry (a missing modality is
    stored as a zero block), :func:`~sga.models.pair_model.masked_prior`."""
    widths = [
        getattr(encoder, f"{m}_dim", 0)
        for m in MODALITIES
        if getattr(encoder, f"use_{m}", True)
    ]
    k = feat1.shape[0]
    if len(widths) < 2 or sum(widths) != feat0.shape[-1]:  # one block: a cosine
        return feat0 @ feat1.transpose(1, 2)

    def blocks(f: Tensor) -> list[tuple[Tensor, Tensor]]:
        parts = torch.split(f, widths, dim=-1)
        return [(x, x.abs().amax(-1) > 0) for x in parts]

    return masked_prior(blocks(feat0.expand(k, -1, -1)), blocks(feat1))


@torch.no_grad()
def build_database(
    pair_model: nn.Module,
    graphs: Sequence[Data],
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
        flat = batch_graphs(chunk, device)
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


def _matched(
    pair_model: nn.Module,
    query: Data,
    db: Database,
    candidates: Tensor,
    allocator: str,
    params: dict[str, Any],
    query_desc: tuple[Tensor, Tensor, Tensor] | None,
    chunk: int,
) -> Iterator[tuple[Tensor, Tensor, Tensor]]:
    """The query matched against the candidates, `chunk` at a time: per chunk
    the probabilities `[K, M+1, n+1]` (dustbin last, `n` the chunk's largest
    candidate), the allocator's `matches0` `[K, M]` and the candidates' masks
    `[K, n]`."""
    device = db.desc.device
    flat_q = None
    if query_desc is None or uses_prior(pair_model.matcher):
        flat_q = batch_graphs([query], device)
    if query_desc is None:
        query_desc = _encode(pair_model.encoder, flat_q)
    d0, p0, m0 = query_desc
    f0 = None if flat_q is None else _prior_feats(pair_model, flat_q)
    if f0 is not None and db.feat is None and candidates.numel():
        raise ValueError("the matcher takes a zero-shot prior: rebuild the database")
    for a in range(0, candidates.numel(), chunk):
        idx = candidates[a : a + chunk].to(device)
        k = idx.numel()
        m1 = db.mask[idx]
        n = int(m1.sum(1).max()) if k else 0
        m1 = m1[:, :n]
        d1, p1 = db.desc[idx, :n], db.pos[idx, :n]
        kwargs: dict[str, Tensor] = {}
        if f0 is not None:
            kwargs["prior"] = stored_prior(pair_model.encoder, f0, db.feat[idx, :n])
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
        yield scores, pred, m1


@torch.no_grad()
def match_scores(
    pair_model: nn.Module,
    query: Data,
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
    out = []
    for scores, pred, _ in _matched(
        pair_model, query, db, candidates, allocator, dict(params or {}),
        query_desc, chunk,
    ):  # fmt: skip
        p = scores[:, :-1, :-1].gather(2, pred.clamp(min=0).unsqueeze(-1)).squeeze(-1)
        out.append((p * (pred >= 0)).sum(1))
    return torch.cat(out) if out else torch.zeros(0, device=db.desc.device)


@torch.no_grad()
def match_candidates(
    pair_model: nn.Module,
    query: Data,
    db: Database,
    candidates: Tensor,
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
    chunk: int = 128,
    query_desc: tuple[Tensor, Tensor, Tensor] | None = None,
) -> list[dict[str, Tensor]]:
    """The query's matches against each candidate, from the stored descriptors
    (as :func:`match_scores`, `query_desc` likewise): per candidate `matches0`
    `[M]` (-1 = none) and `scores` `[M+1, N_k+1]` (its own size, dustbin last),
    what :meth:`sga.Aligner.match` returns for the pair."""
    res = []
    params = dict(params or {})
    for scores, pred, m1 in _matched(
        pair_model, query, db, candidates, allocator, params, query_desc, chunk
    ):
        for b in range(scores.shape[0]):
            n = int(m1[b].sum())
            cols = torch.cat([torch.arange(n), torch.tensor([scores.shape[2] - 1])])
            res.append({"matches0": pred[b], "scores": scores[b][:, cols]})
    return res


def node_descriptors(
    pair_model: nn.Module, query: Data
) -> tuple[Tensor, Tensor, Tensor]:
    """The query's dense `(desc [1, M, D], pos [1, M, 3], mask [1, M])` from the
    alignment encoder."""
    device = next(pair_model.parameters()).device
    return _encode(pair_model.encoder, batch_graphs([query], device))


@torch.no_grad()
def encode_query(
    pair_model: nn.Module, query: Data, retrieval_model: SceneRetrievalModel
) -> tuple[tuple[Tensor, Tensor, Tensor], Tensor]:
    """The query's dense `(desc [1, M, D], pos [1, M, 3], mask [1, M])` from the
    alignment encoder and its CLS `[1, Dc]`; a retrieval model that shares the
    alignment encoder reuses the descriptors (one encoder pass)."""
    q_desc = node_descriptors(pair_model, query)
    if getattr(retrieval_model, "encoder", None) is pair_model.encoder:
        return q_desc, retrieval_model.embedding(q_desc[0], q_desc[2])
    return q_desc, retrieval_model.embed_graphs([query])
