"""Align two scene graphs: correspondences and the rigid transform B<-A (the library
side of ``python -m sga.align``).

M/N: nodes of graph A (0) / B (1), C: candidate correspondences.

Pipeline (:func:`align`):

1. Matching. Zero-shot (no aligner): VLM+Bert cosine, the best zero-shot method
   of the paper (:mod:`sga.models.baselines`): the cosine of the concatenated,
   L2-normalised visual and text features; every node of A proposes its `topk`
   most similar nodes of B above `threshold` as candidates. With an
   :class:`~sga.pipelines.aligner.Aligner`: its MCF or MNN matches and each node's
   `topk` most probable partners (dustbin excluded) are the candidates.
2. Geometric verification (:mod:`sga.geometry.verification`), which knows that
   a partly seen object's box centre moves: the maximum set of candidates whose
   pairwise distances agree within size-dependent tolerances, a robust pose
   (GNC-TLS) fitted to it, then each match of step 1 judged against the pose
   (verified, kept, or rejected) and unmatched nodes re-associated.
3. With point clouds of both graphs, the pose is refined by instance-guided
   registration seeded by the verified matches (:mod:`sga.geometry.clouds`).

With no mutually consistent triple there is no graph pose: the matches of step 1
are returned unverified (``"verified": false``). The result keeps the matches of
step 1 (`model_matches0`) beside the final ones, and how each final match was
decided (`status`).

Text features: the models and the zero-shot threshold work in 384-d SBERT space
(all-MiniLM-L6-v2, :func:`sga.data.text.embed_texts`), while the released JSON
maps carry 768-d text embeddings of the label names; graphs whose text dimension
is not the expected one are re-embedded from their names (said in `notes`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.io import read_json
from sga.data.scene_graph import SceneGraph, shared_modalities
from sga.data.text import TEXT_DIM, embed_texts
from sga.geometry.clouds import CloudPose, assign_to_nodes, refine_pose
from sga.geometry.labels import STRUCTURE_LABELS
from sga.geometry.verification import (
    EXTENT_FACTOR,
    INLIER_THRESHOLD,
    KEEP_SCORE,
    MIN_SIMILARITY,
    Verification,
    place_confidence,
    verify,
)
from sga.metrics.matching import matching_metrics_per_sample
from sga.models.baselines import cosine_matrix, default_threshold, normalized_concat

ZERO_SHOT_THRESHOLD = default_threshold("vlm_bert")  # VLM+Bert cosine
#: a point cloud: xyz `[P, 3]` and the node id of each point `[P]` (or None)
Cloud = tuple[np.ndarray, np.ndarray | None]
TOPK = 3  # candidates per node of A


@dataclass
class Alignment:
    """Result of :func:`align`.

    Attributes:
        matches0: `[M]` long, index into graph B or -1.
        scores: `[M]` method score of each match (cosine zero-shot, match
            probability with a checkpoint; NaN where unmatched).
        similarity: `[M]` feature cosine of each match (NaN where unmatched).
        distance: `[M]` residual |T a - b| in metres (NaN where unmatched or
            unverified).
        transformation: `[4, 4]` float64 B<-A, or None when not verified.
        num_inliers: size of the maximum consistent set of candidates.
        num_candidates: candidate correspondences handed to the verification.
        verified: whether a transform was found and the matches judged by it.
        status: `[M]` how each final match was decided (``"verified"``,
            ``"kept"``, ``"reassociated"``, ``"unverified"``; ``""``
            where unmatched).
        tolerance: `[M]` each match's verification tolerance in metres.
        model_matches0: `[M]` the matcher's own matches before verification
            (allocator output; zero-shot: the best cosine above the threshold).
        model_scores: `[M]` their scores (NaN where none).
        confidence: share of the smaller graph's nodes verified by the pose.
        same_place: whether the two graphs are taken to show the same place
            (:func:`sga.geometry.verification.place_confidence`).
        info: plain details (method, thresholds, notes).
    """

    matches0: np.ndarray
    scores: np.ndarray
    similarity: np.ndarray
    distance: np.ndarray
    transformation: np.ndarray | None
    num_inliers: int
    num_candidates: int
    verified: bool
    status: np.ndarray
    tolerance: np.ndarray
    model_matches0: np.ndarray
    model_scores: np.ndarray
    confidence: float = 0.0
    same_place: bool = False
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------
# features


def _has_names(graph: SceneGraph) -> bool:
    return graph.num_nodes > 0 and all(n.strip() for n in graph.names)


def _source(graph: SceneGraph, default: str) -> str:
    return str(graph.meta.get("source", default))


def with_text_dim(
    graph: SceneGraph, dim: int, name: str = "graph", notes: list[str] | None = None
) -> SceneGraph:
    """`graph` with `dim`-d text features, re-embedding the names with SBERT if needed.

    Raises:
        DataError: naming the file and field when the text dimension differs and
            cannot be fixed (no label names, or `dim` is not SBERT's 384).
    """
    got = None if graph.text is None else graph.text.shape[1]
    if got == dim:
        return graph
    src = _source(graph, name)
    if dim != TEXT_DIM or not _has_names(graph):
        why = "no label names to re-embed" if dim == TEXT_DIM else "not SBERT's 384"
        raise DataError(
            f"{got}-d text features, {dim}-d expected ({why})",
            path=src,
            field="text_embedding",
        )
    if notes is not None:
        notes.append(
            f"{src}: {got}-d text features re-embedded from the label names "
            f"with SBERT ({TEXT_DIM}-d)"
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


def candidates_topk(sim: torch.Tensor, threshold: float, topk: int) -> np.ndarray:
    """Candidate pairs `[C, 2]` (i, j): the `topk` best j per i with sim > threshold."""
    m, n = sim.shape
    if m == 0 or n == 0 or topk <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    k = min(topk, n)
    val, idx = sim.topk(k, dim=1)  # [M, K]
    i = torch.arange(m)[:, None].expand(m, k)
    keep = val > threshold
    return torch.stack([i[keep], idx[keep]], dim=1).numpy().astype(np.int64)


# ---------------------------------------------------------------------------
# the pipeline


def align(
    graph0: SceneGraph,
    graph1: SceneGraph,
    aligner: Any | None = None,
    allocator: Literal["mcf", "mnn"] = "mcf",
    threshold: float = ZERO_SHOT_THRESHOLD,
    topk: int = TOPK,
    inlier_threshold: float = INLIER_THRESHOLD,
    extent_factor: float = EXTENT_FACTOR,
    min_similarity: float = MIN_SIMILARITY,
    keep_score: float = KEEP_SCORE,
    keep_text: bool = False,
    notes: list[str] | None = None,
    cloud0: Cloud | None = None,
    cloud1: Cloud | None = None,
) -> Alignment:
    """Match graph A (`graph0`) to graph B (`graph1`) and fit the transform B<-A.

    Args:
        graph0: graph A.
        graph1: graph B.
        aligner: a :class:`sga.Aligner`; None = zero-shot VLM+Bert cosine.
        allocator: allocator of the aligner (``"mcf"`` or ``"mnn"``).
        threshold: zero-shot cosine a candidate must exceed.
        topk: candidates per node of A (zero-shot: above `threshold`; with a
            checkpoint: the most probable ones, besides the allocator's match).
        inlier_threshold: the verification tolerance of a point-like object
            (metres; :mod:`sga.geometry.verification`).
        extent_factor: share of an object's half box diagonal its centre may
            move between two observations (the tolerance grows with it).
        min_similarity: smallest feature cosine of a re-associated match.
        keep_score: a model match at least this confident gets twice the room
            before the pose rejects it.
        keep_text: zero-shot only: use the graphs' own text features even when
            they are not 384-d SBERT (both graphs must then agree).
        notes: list that receives human-readable notes (re-embedding, fallbacks).
        cloud0: graph A's point cloud `(xyz [P0, 3], node id per point [P0] or
            None)` in A's frame (:func:`sga.geometry.clouds.read_cloud`); with
            `cloud1`, the pose is refined by instance-guided registration of
            the clouds (:func:`sga.geometry.clouds.refine_pose`).
        cloud1: graph B's cloud, in B's frame.

    Returns:
        An :class:`Alignment`.

    Raises:
        DataError: feature dimensions that do not fit the checkpoint or each other.
    """
    notes = [] if notes is None else notes
    if (cloud0 is None) != (cloud1 is None):
        raise DataError("give both clouds or none", field="cloud")
    for g, name in ((graph0, "graph A"), (graph1, "graph B")):
        if g.num_nodes == 0:
            raise DataError(
                "has no object nodes: nothing to align",
                path=_source(g, name),
                field="object_nodes.nodes",
            )
    info: dict[str, Any] = {
        "method": "zero_shot_vlm_bert" if aligner is None else "checkpoint",
        "inlier_threshold": inlier_threshold,
        "extent_factor": extent_factor,
        "min_similarity": min_similarity,
        "keep_score": keep_score,
    }
    if aligner is None:
        graph0, graph1, c = _zero_shot_candidates(
            graph0, graph1, threshold, topk, keep_text, notes
        )
        info.update(threshold=threshold, topk=topk)
    else:
        graph0, graph1, c = _checkpoint_candidates(
            graph0, graph1, aligner, allocator, topk, notes
        )
        info.update(allocator=allocator)
    info["modalities"] = (
        shared_modalities(graph0, graph1)
        if aligner is None
        else aligner.modalities(graph0, graph1)
    )
    sim = c.similarity  # [M, N] float32: the one dense matrix of the pipeline
    m = graph0.num_nodes
    model0 = np.full(m, -1, dtype=np.int64)
    model0[c.first[:, 0]] = c.first[:, 1]
    model_scores = _at(c.scores, model0)
    ci, cj = c.candidates[:, 0], c.candidates[:, 1]
    v = verify(
        graph0.pos.double().numpy(),
        graph1.pos.double().numpy(),
        graph0.size.double().numpy(),
        graph1.size.double().numpy(),
        c.candidates,
        c.scores[ci, cj].astype(np.float64),
        model0,
        model_scores,
        sim,
        base=inlier_threshold,
        beta=extent_factor,
        min_similarity=min_similarity,
        keep_score=keep_score,
        structural0=np.array([n in STRUCTURE_LABELS for n in graph0.names], bool),
    )
    verified = v.transformation is not None
    if not verified:
        notes.append(
            f"no rigid transform ({len(c.candidates)} candidates, "
            f"{len(v.consistent)} mutually consistent): returning the unverified "
            "matches"
        )
    confidence, same_place = place_confidence(
        len(v.consistent), v.status, graph0.num_nodes, graph1.num_nodes
    )
    if not same_place:
        notes.append(
            f"not taken for the same place ({len(v.consistent)} mutually "
            f"consistent matches, confidence {confidence:.2f})"
        )
    T = v.transformation
    if cloud0 is not None:
        cloud_pose = _cloud_pose(graph0, graph1, cloud0, cloud1, v)
        T = cloud_pose.transformation
        info["cloud_registration"] = {
            "method": cloud_pose.method,
            "fitness": cloud_pose.fitness,
            "inlier_rmse": cloud_pose.inlier_rmse,
            "candidates": cloud_pose.candidates,
            "graph_transform_b_from_a": None
            if v.transformation is None
            else v.transformation.tolist(),
        }
    return Alignment(
        matches0=v.matches0,
        scores=_at(c.scores, v.matches0),
        similarity=_at(sim, v.matches0),
        distance=v.distance,
        transformation=T,
        num_inliers=len(v.consistent),
        num_candidates=len(c.candidates),
        verified=verified,
        status=v.status,
        tolerance=v.tolerance,
        model_matches0=model0,
        model_scores=model_scores,
        confidence=confidence,
        same_place=same_place,
        info=info,
    )


def _cloud_pose(
    graph0: SceneGraph,
    graph1: SceneGraph,
    cloud0: Cloud,
    cloud1: Cloud,
    v: Verification,
) -> CloudPose:
    """The verified matches (structure labels left out) guide the clouds' pose."""
    (xyz0, ids0), (xyz1, ids1) = cloud0, cloud1
    ids0 = assign_to_nodes(xyz0, graph0) if ids0 is None else ids0
    ids1 = assign_to_nodes(xyz1, graph1) if ids1 is None else ids1
    pairs = [
        (graph0.ids[i], graph1.ids[int(v.matches0[i])])
        for i in np.flatnonzero(v.matches0 >= 0)
        if graph0.names[i] not in STRUCTURE_LABELS
    ]
    return refine_pose(xyz0, ids0, xyz1, ids1, pairs, v.transformation)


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
        candidates=candidates_topk(sim, threshold, topk),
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
) -> tuple[SceneGraph, SceneGraph, _Candidates]:
    """The aligner's allocator matches plus each row's `topk` probabilities."""
    vl_dim, text_dim = aligner.dims
    if "vl" in aligner.model.modalities:
        for g, name in ((graph0, "graph A"), (graph1, "graph B")):
            _check_vl(g, vl_dim, name, aligner.model.learn_missing)
    graph0 = with_text_dim(graph0, text_dim, "graph A", notes)
    graph1 = with_text_dim(graph1, text_dim, "graph B", notes)
    out = aligner.match(graph0, graph1, allocator=allocator)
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


# ---------------------------------------------------------------------------
# ground truth and output


def read_pairs(path: str | Path) -> dict[str, str]:
    """A ground-truth file: a JSON object {id_a: id_b} (strict JSON).

    Raises:
        DataError: unreadable, not JSON, or not an object of strings/numbers.
    """
    doc = read_json(path)
    if not isinstance(doc, dict) or not all(
        isinstance(v, str | int) and not isinstance(v, bool) for v in doc.values()
    ):
        raise DataError("must be a JSON object {id_a: id_b}", path=path)
    return {str(k): str(v) for k, v in doc.items()}


def ground_truth(
    graph0: SceneGraph,
    graph1: SceneGraph,
    pairs: dict[str, str] | None = None,
    by_id: bool = False,
    source: str | None = None,
) -> np.ndarray:
    """Ground-truth matches0 `[M]` from an {id_a: id_b} dict or from equal node ids.

    Raises:
        DataError: an id of `pairs` that is not in its graph (naming `source`).
    """
    gt = np.full(graph0.num_nodes, -1, dtype=np.int64)
    i0 = {n: i for i, n in enumerate(graph0.ids)}
    i1 = {n: i for i, n in enumerate(graph1.ids)}
    if pairs is not None:
        for a, b in pairs.items():
            if str(a) not in i0 or str(b) not in i1:
                missing = str(a) if str(a) not in i0 else str(b)
                side = "A" if str(a) not in i0 else "B"
                raise DataError(
                    f"node id '{missing}' is not in graph {side}", path=source
                )
            gt[i0[str(a)]] = i1[str(b)]
    elif by_id:
        for n, i in i0.items():
            gt[i] = i1.get(n, -1)
    return gt


def metrics(pred0: np.ndarray, gt0: np.ndarray) -> dict[str, float]:
    """Accuracy, precision, recall, F1 of one pair (:mod:`sga.metrics` definitions)."""
    m = matching_metrics_per_sample(
        torch.as_tensor(pred0)[None], torch.as_tensor(gt0)[None]
    )
    return {k: float(m[k][0]) for k in ("accuracy", "precision", "recall", "f1")}


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def to_json(
    result: Alignment,
    graph0: SceneGraph,
    graph1: SceneGraph,
    gt0: np.ndarray | None = None,
) -> dict[str, Any]:
    """The result as plain JSON-able data (see the module docstring)."""
    matches = []
    for i in np.flatnonzero(result.matches0 >= 0):
        j = int(result.matches0[i])
        matches.append(
            {
                "id_a": graph0.ids[i],
                "id_b": graph1.ids[j],
                "index_a": int(i),
                "index_b": j,
                "name_a": graph0.names[i],
                "name_b": graph1.names[j],
                "score": _num(result.scores[i]),
                "similarity": _num(result.similarity[i]),
                "distance": _num(result.distance[i]),
                "tolerance": _num(result.tolerance[i]),
                "verification": str(result.status[i]),
            }
        )
    model_matches = [
        {
            "id_a": graph0.ids[i],
            "id_b": graph1.ids[int(result.model_matches0[i])],
            "index_a": int(i),
            "index_b": int(result.model_matches0[i]),
            "score": _num(result.model_scores[i]),
            "kept": bool(result.matches0[i] == result.model_matches0[i]),
        }
        for i in np.flatnonzero(result.model_matches0 >= 0)
    ]
    doc: dict[str, Any] = {
        "graph_a": _source(graph0, "graph A"),
        "graph_b": _source(graph1, "graph B"),
        "num_nodes_a": graph0.num_nodes,
        "num_nodes_b": graph1.num_nodes,
        "matches": matches,
        "num_matches": len(matches),
        "model_matches": model_matches,
        "num_model_matches": len(model_matches),
        "transform_b_from_a": None
        if result.transformation is None
        else result.transformation.tolist(),
        "num_inliers": result.num_inliers,
        "num_candidates": result.num_candidates,
        "verified": result.verified,
        "confidence": result.confidence,
        "same_place": result.same_place,
        **result.info,
    }
    if gt0 is not None:
        doc["metrics"] = metrics(result.matches0, gt0)
        doc["model_metrics"] = metrics(result.model_matches0, gt0)
    return doc
