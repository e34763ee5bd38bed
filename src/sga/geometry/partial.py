"""Partial rescans of a labelled scan: what a robot's second visit of a room sees.
P: points, M/N: nodes of graph A (0) / B (1).

A real rescan sees a contiguous part of the room, each object only from the few
places the sensor passed (so its box shrinks and its centre moves), and some
objects not at all. :func:`partial_rescan` makes such a view of a labelled scan:

1. a crop: a slab of the room along a random horizontal direction, covering a
   random share of its extent;
2. viewpoints: a few random sensor positions in the crop at head height; of each
   object only the points on a side facing some viewpoint are kept (those whose
   offset from the object's centroid points towards the sensor, up to a margin);
3. dropouts: each object is left out with probability `drop`.

:func:`rescan_pair` makes two such views of one scan, builds their scene graphs
with the project's own geometry (:func:`sga.geometry.graph_from_labelled_points`),
gives each object a visual feature (a random per-object signature plus
per-observation noise, as a detector's embedding of the same object differs
between views) and moves graph A by a random rigid motion. The ground truth is
the shared instance id.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sga.data.scene_graph import SceneGraph
from sga.geometry.graph import graph_from_labelled_points
from sga.geometry.rigid import apply, random_motion

VL_DIM = 256


def partial_rescan(
    xyz: np.ndarray,
    instance_ids: np.ndarray,
    rng: np.random.Generator,
    *,
    keep: tuple[float, float] = (0.55, 0.85),
    viewpoints: tuple[int, int] = (1, 3),
    margin: float = 0.15,
    drop: float = 0.1,
    ignore_id: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """One partial view (module docstring) of points `[P, 3]` with instance ids `[P]`.

    Args:
        xyz: scan points (metres, z up).
        instance_ids: instance id per point (`ignore_id` = unannotated).
        rng: random generator (crop, viewpoints, dropouts).
        keep: range of the share of the room's extent the crop covers.
        viewpoints: range (inclusive) of the number of sensor positions.
        margin: metres behind an object's centroid still counted as facing.
        drop: probability that an object is not seen at all.
        ignore_id: unannotated id (its points follow the crop only).

    Returns:
        The kept points `[P', 3]` and their instance ids `[P']`.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    ids = np.asarray(instance_ids)
    a = rng.uniform(0, 2 * np.pi)
    u = np.array([np.cos(a), np.sin(a), 0.0])
    t = xyz @ u
    lo, hi = t.min(), t.max()
    width = rng.uniform(*keep) * (hi - lo)
    start = rng.uniform(lo, hi - width)
    inside = (t >= start) & (t <= start + width)
    crop = xyz[inside]
    k = int(rng.integers(viewpoints[0], viewpoints[1] + 1))
    cmin, cmax = crop.min(0), crop.max(0)
    views = np.column_stack(
        [
            rng.uniform(cmin[0], cmax[0], k),
            rng.uniform(cmin[1], cmax[1], k),
            rng.uniform(1.2, 1.8, k) + cmin[2],
        ]
    )
    keep_pt = inside.copy()
    for i in np.unique(ids[inside]):
        if i == ignore_id:
            continue
        sel = np.flatnonzero(inside & (ids == i))
        if rng.random() < drop:
            keep_pt[sel] = False
            continue
        c = xyz[sel].mean(0)
        to_view = views - c
        to_view /= np.linalg.norm(to_view, axis=1, keepdims=True) + 1e-9
        facing = ((xyz[sel] - c) @ to_view.T >= -margin).any(1)
        keep_pt[sel[~facing]] = False
    return xyz[keep_pt], ids[keep_pt]


@dataclass
class RescanPair:
    """Two partial views of one scan as graphs, with the ground truth.

    Attributes:
        graph0: graph A, moved by `T_true^-1` (its own frame).
        graph1: graph B, in the scan's frame.
        T_true: `[4, 4]` B<-A.
        matches0: `[M]` ground truth (index into graph B, -1 = not in B).
        points0: A's points `[P0, 3]` in A's frame; ids0: their instance ids.
        points1: B's points `[P1, 3]`; ids1: their instance ids.
    """

    graph0: SceneGraph
    graph1: SceneGraph
    T_true: np.ndarray
    matches0: np.ndarray
    points0: np.ndarray
    ids0: np.ndarray
    points1: np.ndarray
    ids1: np.ndarray


def rescan_pair(
    xyz: np.ndarray,
    instance_ids: np.ndarray,
    names: dict,
    seed: int,
    trial: int,
    *,
    feature_noise: float = 0.6,
    instance_share: float = 0.5,
    max_translation: float = 5.0,
) -> RescanPair:
    """Two partial rescans of one labelled scan (module docstring).

    Args:
        xyz: scan points `[P, 3]`; instance_ids: `[P]`; names: id -> label.
        seed: seed of the object signatures and of the trials.
        trial: trial number (crops, views, dropouts, motion).
        feature_noise: per-observation noise of the visual features, relative
            to the signature's norm.
        instance_share: weight of the per-instance part of an object's
            signature beside its label's part (0 = objects of a label look alike).
        max_translation: largest translation of the motion (metres).
    """
    rng = np.random.default_rng([seed, trial])
    sig_rng = np.random.default_rng([seed, 10**6])
    objects = sorted(int(i) for i in np.unique(instance_ids) if i != 0)
    # appearance = the label's look + the instance's own, so that objects of
    # one label (chairs of one set) are hard to tell apart, as in real scans
    labels = {names[i]: sig_rng.normal(size=VL_DIM) for i in objects}
    sig = {
        i: labels[names[i]] + instance_share * sig_rng.normal(size=VL_DIM)
        for i in objects
    }

    def view(pts: np.ndarray, ids: np.ndarray) -> SceneGraph:
        vl = {}
        for i in np.unique(ids):
            if i in sig:
                scale = feature_noise * np.linalg.norm(sig[i]) / np.sqrt(VL_DIM)
                vl[i] = (sig[i] + rng.normal(size=VL_DIM) * scale).astype(np.float32)
        return graph_from_labelled_points(pts, ids, names, vl=vl)

    p0, i0 = partial_rescan(xyz, instance_ids, rng)
    p1, i1 = partial_rescan(xyz, instance_ids, rng)
    T = random_motion(rng, max_translation)
    p0 = apply(np.linalg.inv(T), p0)  # A's own frame
    g0, g1 = view(p0, i0), view(p1, i1)
    where = {n: j for j, n in enumerate(g1.ids)}
    gt = np.array([where.get(n, -1) for n in g0.ids], dtype=np.int64)
    return RescanPair(g0, g1, T, gt, p0, i0, p1, i1)
