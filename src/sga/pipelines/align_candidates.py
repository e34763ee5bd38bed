"""Step 1 of :func:`sga.pipelines.align_graphs.align`: candidate correspondences,
zero-shot (VLM+Bert cosine) or from a checkpoint's matches and scores.

M/N: nodes of graph A (0) / B (1), C: candidate correspondences.

Text features: the models and the zero-shot threshold work in 384-d SBERT space
(all-MiniLM-L6-v2, :func:`sga.data.text.embed_texts`), while the released JSON
maps carry 768-d text embeddings of the label names; graphs whose text dimension
is not the expected one are re-embedded from their names (:func:`with_text_dim`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph, shared_modalities
from sga.data.text import TEXT_DIM, embed_texts
from sga.models.baselines import cosine_matrix, default_threshold, normalized_concat

ZERO_SHOT_THRESHOLD = default_threshold("vlm_bert")  # VLM+Bert cosine


TOPK = 3  # candidates per node of A
TIE = 1e-3  # cosines this close to a node's TOPK-th best are candidates too


def _source(graph: SceneGraph, default: str) -> str:
    return str(graph.meta.get("source", default))


def _has_names(graph: SceneGraph) -> bool:
    return graph.num_nodes > 0 and all(n.strip() for n in graph.names)


def with_text_dim(
    graph: SceneGraph, dim: int, name: str = "graph", notes: list[str] | None = None
) -> SceneGraph:
    """`graph` with `dim`-d text features, re-embedding the names with SBERT if needed
    (a graph without nodes gets an empty `[0, dim]`).

    Raises:
        DataError: naming the file and field when the text dimension differs and
            cannot be fixed (no label names, or `dim` is not SBERT's 384).
    """
    got = None if graph.text is None else graph.text.shape[1]
    if got == dim:
        return graph
    if graph.num_nodes == 0:  # nothing to embed (a frame that saw no object)
        text = torch.zeros(0, dim, dtype=graph.pos.dtype)
        return replace(graph, text=text, meta=dict(graph.meta))
    src = _source(graph, name)
    if dim != TEXT_DIM or not _has_names(graph):
        why = "no label names to re-embed" if dim == TEXT_DIM else "not SBERT's 384"
        raise DataError(
            f"{got}-d text features, {dim}-d expected ({why})",
            path=src,
            field="text_embedding",
        )
    if notes is not None:
        what = "no text features" if got is None else f"{got}-d text features"
        notes.append(
            f"{src}: {what}; the label names embedded with SBERT ({TEXT_DIM}-d)"
        )
    text = torch.from_numpy(embed_texts(graph.names)).to(graph.pos.dtype)
    return replace(graph, text=text, meta=dict(graph.meta))


def _check_vl(
    graph: SceneGraph, dim: int | None, name: str, learn_missing: bool
) -> None:
    got = 0 if graph.vl is None else graph.vl.shape[1]
    if got == 0 and learn_missing:
        return  # the model reads them as absent
    if got == 0 and dim is not None:
        raise DataError(
            f"no visual features, and this checkpoint ({dim}-d) was trained"
            " without modality dropout: align without --ckpt (zero-shot) or with a"
            " checkpoint trained with modality_dropout (make demo's)",
            path=_source(graph, name),
            field="visual_embedding",
        )
    if dim is not None and got != dim:
        raise DataError(
            f"{got}-d visual features, {dim}-d expected",
            path=_source(graph, name),
            field="visual_embedding",
        )


def zero_shot_similarity(graph0: SceneGraph, graph1: SceneGraph) -> torch.Tensor:
    """VLM+Bert cosine `[M, N]`: mean of the visual and the text cosines.

    Uses the parts both graphs carry
    (:func:`sga.models.baselines.normalized_concat`).
    """

    parts0, parts1 = [], []
    for key in shared_modalities(graph0, graph1):
        a, b = getattr(graph0, key), getattr(graph1, key)
        if a.shape[1] != b.shape[1]:
            field = "visual_embedding" if key == "vl" else "text_embedding"
            raise DataError(
                f"{b.shape[1]}-d features, graph A has {a.shape[1]}-d",
                path=_source(graph1, "graph B"),
                field=field,
            )
        parts0.append(a)
        parts1.append(b)
    if not parts0:
        raise DataError(
            "neither graph pair shares visual or text features",
            path=_source(graph1, "graph B"),
            field="visual_embedding",
        )
    f0, f1 = normalized_concat(parts0), normalized_concat(parts1)
    return cosine_matrix(f0[None], f1[None])[0]


def candidates_topk(
    sim: torch.Tensor, threshold: float, topk: int, tie: float | None = None
) -> np.ndarray:
    """Candidate pairs `[C, 2]` (i, j): the `topk` best j per i with sim > threshold.

    With `tie`, every j within `tie` of row i's `topk`-th best similarity is a
    candidate too: graphs named by labels alone give every chair of B the same
    cosine to a chair of A, and the right one must not be cut by index order.
    """
    m, n = sim.shape
    if m == 0 or n == 0 or topk <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    k = min(topk, n)
    val, idx = sim.topk(k, dim=1)  # [M, K]
    if tie is not None:
        keep = (sim >= val[:, -1:] - tie) & (sim > threshold)  # [M, N]
        return keep.nonzero().numpy().astype(np.int64)
    i = torch.arange(m)[:, None].expand(m, k)
    keep = val > threshold
    return torch.stack([i[keep], idx[keep]], dim=1).numpy().astype(np.int64)


def _at(table: np.ndarray, matches0: np.ndarray) -> np.ndarray:
    """`table[i, matches0[i]]` as float64 `[M]` (NaN where unmatched)."""
    out = np.full(len(matches0), np.nan)
    ok = np.flatnonzero(matches0 >= 0)
    out[ok] = table[ok, matches0[ok]].astype(np.float64)
    return out


@dataclass
class _Candidates:
    """What a matching step hands to the verification."""

    candidates: np.ndarray  # [C, 2] (i, j) for RANSAC
    first: np.ndarray  # [F, 2] the method's own matches (returned if unverified)
    scores: np.ndarray  # [M, N] the method's score of every pair
    similarity: np.ndarray  # [M, N] float32 VLM+Bert cosine (association gate)


def _zero_shot_candidates(
    graph0: SceneGraph,
    graph1: SceneGraph,
    threshold: float,
    topk: int,
    keep_text: bool,
    notes: list[str],
) -> tuple[SceneGraph, SceneGraph, _Candidates]:
    """VLM+Bert cosine: each node's `topk` partners above `threshold`."""
    if not keep_text:
        graph0 = with_text_dim(graph0, TEXT_DIM, "graph A", notes)
        graph1 = with_text_dim(graph1, TEXT_DIM, "graph B", notes)
    sim = zero_shot_similarity(graph0, graph1)
    cand = _Candidates(
        candidates=candidates_topk(sim, threshold, topk, TIE),
        first=candidates_topk(sim, threshold, 1),
        scores=sim.numpy(),  # the same array as the gate: no copy
        similarity=sim.numpy(),
    )
    return graph0, graph1, cand


def _checkpoint_candidates(
    graph0: SceneGraph,
    graph1: SceneGraph,
    aligner: Any,
    allocator: str,
    topk: int,
    notes: list[str],
    matched: dict | None = None,
) -> tuple[SceneGraph, SceneGraph, _Candidates]:
    """The aligner's allocator matches plus each row's `topk` probabilities
    (`matched`: the aligner's match of these graphs, already computed)."""
    vl_dim, text_dim = aligner.dims
    if "vl" in aligner.model.modalities:
        for g, name in ((graph0, "graph A"), (graph1, "graph B")):
            _check_vl(g, vl_dim, name, aligner.model.learn_missing)
    graph0 = with_text_dim(graph0, text_dim, "graph A", notes)
    graph1 = with_text_dim(graph1, text_dim, "graph B", notes)
    out = (
        matched
        if matched is not None
        else aligner.match(graph0, graph1, allocator=allocator)
    )
    pred = out["matches0"].numpy()
    i = np.flatnonzero(pred >= 0)
    first = np.stack([i, pred[i]], axis=1).astype(np.int64)
    probs = out["scores"][:-1, :-1].float()  # [M, N] without the dustbin
    # RANSAC sees the allocator's matches and each row's top-k probabilities:
    # an allocator that sends an unsure node to the dustbin still proposes it
    candidates = np.unique(
        np.concatenate([first, candidates_topk(probs, 0.0, topk)]), axis=0
    )
    cand = _Candidates(
        candidates=candidates,
        first=first,
        scores=probs.numpy(),
        similarity=zero_shot_similarity(graph0, graph1).numpy(),
    )
    return graph0, graph1, cand
