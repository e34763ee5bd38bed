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
   registration seeded by the verified matches (:mod:`sga.geometry.cloud_pose`).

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

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sga.data.errors import DataError
from sga.data.scene_graph import UPRIGHT, SceneGraph, shared_modalities
from sga.geometry.cloud_pose import CloudPose, assign_to_nodes, refine_pose
from sga.geometry.labels import STRUCTURE_LABELS
from sga.geometry.verification import (
    EXTENT_FACTOR,
    INLIER_THRESHOLD,
    KEEP_SCORE,
    MIN_SIMILARITY,
    Verification,
    half_diagonals,
    place_decision,
    tolerances,
    verify,
)
from sga.pipelines.align_candidates import (
    TOPK,
    ZERO_SHOT_THRESHOLD,
    _at,
    _checkpoint_candidates,
    _source,
    _zero_shot_candidates,
)

#: a point cloud: xyz `[P, 3]` and the node id of each point `[P]` (or None)
Cloud = tuple[np.ndarray, np.ndarray | None]
ALLOCATOR = "mcf"  # the aligner's allocator align() uses, the paper's Final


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
        confidence: share of the smaller graph's nodes whose match agrees with
            the pose.
        same_place: whether the two graphs are taken to show the same place:
            True, False, or None when unsure
            (:func:`sga.geometry.verification.place_decision`).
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
    same_place: bool | None = False
    info: dict = field(default_factory=dict)
    chance: int = 0  # the consistent set chance gives these candidates


# ---------------------------------------------------------------------------
# features


# ---------------------------------------------------------------------------
# the pipeline


def option_problem(
    inlier_threshold: float = INLIER_THRESHOLD,
    extent_factor: float = EXTENT_FACTOR,
    min_similarity: float = MIN_SIMILARITY,
    keep_score: float = KEEP_SCORE,
    topk: int = TOPK,
    **others: Any,
) -> str | None:
    """What is wrong with :func:`align`'s options, if anything: a tolerance that
    means nothing (a negative or NaN one accepts nothing, and the answer says
    "not the same place"); `others` are its other options, not checked here."""
    rules = {
        "inlier_threshold": (inlier_threshold, "finite and > 0", lambda x: x > 0),
        "extent_factor": (extent_factor, "finite and >= 0", lambda x: x >= 0),
        "min_similarity": (min_similarity, "finite", lambda x: True),
        "keep_score": (keep_score, "finite", lambda x: True),
        "topk": (topk, "at least 1", lambda x: x >= 1),
    }
    for name, (value, says, ok) in rules.items():
        if not (math.isfinite(value) and ok(value)):
            return f"{name} must be {says}, got {value}"
    return None


def align(
    graph0: SceneGraph,
    graph1: SceneGraph,
    aligner: Any | None = None,
    allocator: Literal["mcf", "mnn"] = ALLOCATOR,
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
    upright: bool | None = None,
    matched: dict | None = None,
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
            None)` in A's frame (:func:`sga.geometry.cloud_pose.read_cloud`); with
            `cloud1`, the pose is refined by instance-guided registration of
            the clouds (:func:`sga.geometry.cloud_pose.refine_pose`).
        cloud1: graph B's cloud, in B's frame.
        upright: the two frames share their z (gravity) axis, so the pose is a
            yaw and a translation (:func:`sga.geometry.verification.verify`);
            None: when both graphs say so (``meta["upright"]``: Spark-DSG and
            ``.house`` files are mappers' world frames).
        matched: with an aligner, its :meth:`~sga.Aligner.match` of the two
            graphs (allocator `allocator`) when already computed, e.g. by
            :meth:`~sga.Aligner.match_many` over several maps at once.

    Returns:
        An :class:`Alignment`.

    Raises:
        DataError: feature dimensions that do not fit the checkpoint or each other.
        ValueError: a tolerance that is not finite and positive (`inlier_threshold`)
            or not finite and >= 0 (`extent_factor`), a `min_similarity` or
            `keep_score` that is not finite, a `topk` below 1.
    """
    why = option_problem(
        inlier_threshold, extent_factor, min_similarity, keep_score, topk
    )
    if why:
        raise ValueError(why)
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
    if upright is None:
        upright = bool(graph0.meta.get(UPRIGHT) and graph1.meta.get(UPRIGHT))
    info: dict[str, Any] = {
        "method": "zero_shot_vlm_bert" if aligner is None else "checkpoint",
        "upright": upright,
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
            graph0, graph1, aligner, allocator, topk, notes, matched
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
        upright=upright,
    )
    verified = v.transformation is not None
    if not verified:
        notes.append(
            f"no rigid transform ({len(c.candidates)} candidates, "
            f"{len(v.consistent)} mutually consistent): returning the unverified "
            "matches"
        )
    confidence, same_place = place_decision(
        len(v.consistent), v.chance, v.status, graph0.num_nodes, graph1.num_nodes
    )
    if not same_place:
        notes.append(
            f"{'unsure whether' if same_place is None else 'not taken for'} the "
            f"same place ({len(v.consistent)} mutually consistent matches, "
            f"{v.chance} by chance, confidence {confidence:.2f})"
        )
    T = v.transformation
    if cloud0 is not None:
        cloud_pose = _cloud_pose(
            graph0, graph1, cloud0, cloud1, v, inlier_threshold, extent_factor
        )
        T = cloud_pose.transformation
        info["cloud_registration"] = {
            "method": cloud_pose.method,
            "fitness": cloud_pose.fitness,
            "inlier_rmse": cloud_pose.inlier_rmse,
            "candidates": cloud_pose.candidates,
            "overrules_matches": cloud_pose.overrules_matches,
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
        chance=v.chance,
    )


def _cloud_pose(
    graph0: SceneGraph,
    graph1: SceneGraph,
    cloud0: Cloud,
    cloud1: Cloud,
    v: Verification,
    base: float,
    beta: float,
) -> CloudPose:
    """The verified matches (structure labels left out) guide the clouds' pose;
    the consistent set, with its tolerances (`base`, `beta`), is what each
    candidate's agreement is measured against."""
    (xyz0, ids0), (xyz1, ids1) = cloud0, cloud1
    ids0 = assign_to_nodes(xyz0, graph0) if ids0 is None else ids0
    ids1 = assign_to_nodes(xyz1, graph1) if ids1 is None else ids1
    kept = [
        i for i in np.flatnonzero(v.matches0 >= 0)
        if graph0.names[i] not in STRUCTURE_LABELS
    ]  # fmt: skip
    pairs = [(graph0.ids[i], graph1.ids[int(v.matches0[i])]) for i in kept]
    anchors = None
    if v.transformation is not None and len(v.consistent):
        i, j = v.consistent[:, 0], v.consistent[:, 1]
        tol = tolerances(
            half_diagonals(graph0.size.double().numpy()),
            half_diagonals(graph1.size.double().numpy()),
            v.consistent, base, beta,
        )  # fmt: skip
        anchors = (graph0.pos.double().numpy()[i], graph1.pos.double().numpy()[j], tol)
    return refine_pose(xyz0, ids0, xyz1, ids1, pairs, v.transformation, anchors=anchors)


# ---------------------------------------------------------------------------
# ground truth and output
