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

:func:`second_scan` prepares a real second visit instead (`scene0000_01` for
`scene0000_00`): it is registered onto the first scan (FPFH + RANSAC + ICP,
:func:`sga.geometry.registration.register`) and its instances associated with
the first scan's by 3D IoU (:func:`sga.geometry.association.associate_instances`);
associated instances take the first scan's id, the others new ids. Given to
:func:`rescan_pair` as `second`, view B is made from it, so the two views differ
as two real scans do (other reconstruction, moved objects) besides the crops.
The ground truth is then the project's registration and association, not an
annotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sga.data.scene_graph import SceneGraph
from sga.geometry.association import associate_instances
from sga.geometry.graph_from_points import graph_from_labelled_points
from sga.geometry.registration import register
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


@dataclass
class SecondScan:
    """A second scan of a room in the first scan's frame (:func:`second_scan`).

    Attributes:
        xyz: its points `[P, 3]`, registered onto the first scan.
        instance_ids: `[P]`: the associated first-scan id, a new id (above every
            first-scan id) for an instance seen only here, 0 = unannotated.
        names: instance id -> label, of both scans.
        associated: number of instances associated with the first scan's.
        fitness: the registration's fitness.
    """

    xyz: np.ndarray
    instance_ids: np.ndarray
    names: dict
    associated: int
    fitness: float


def _clouds(xyz: np.ndarray, ids: np.ndarray) -> dict[int, np.ndarray]:
    return {int(i): xyz[ids == i] for i in np.unique(ids) if i != 0}


def second_scan(
    xyz0: np.ndarray,
    ids0: np.ndarray,
    names0: dict,
    xyz1: np.ndarray,
    ids1: np.ndarray,
    names1: dict,
    seed: int = 0,
) -> SecondScan:
    """Register scan 1 onto scan 0 and relabel its instances (module docstring).

    Args:
        xyz0, ids0, names0: the first scan's points `[P0, 3]`, instance ids and
            id -> label.
        xyz1, ids1, names1: the second scan's.
        seed: RANSAC seed of the registration.
    """
    r = register(xyz1, xyz0, "fpfh", seed=seed)
    moved = apply(r.transformation, np.asarray(xyz1, dtype=np.float64))
    pairs = associate_instances(
        _clouds(np.asarray(xyz1), ids1), _clouds(np.asarray(xyz0), ids0),
        names1, names0, r.transformation,
    )  # fmt: skip
    to0 = {int(a): int(b) for a, b, _ in pairs}
    base = int(max(np.max(ids0), np.max(ids1))) + 1
    relabel = {
        int(i): to0.get(int(i), base + int(i)) for i in np.unique(ids1) if i != 0
    }
    ids = np.array([relabel.get(int(i), 0) for i in ids1], dtype=np.int64)
    names = {int(k): v for k, v in names0.items()}
    names.update({relabel[int(k)]: v for k, v in names1.items() if int(k) in relabel})
    return SecondScan(moved, ids, names, len(pairs), float(r.fitness))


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
    second: SecondScan | None = None,
    crop: float | None = None,
    swap: bool = False,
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
        second: a second scan of the room (:func:`second_scan`): view B is made
            from it instead of from `xyz`.
        crop: a frame against a map: view A is a crop of exactly this share of
            the room (0.5: half-room, 0.25: quarter-room; its objects partly
            seen from 1-3 viewpoints, 10 % dropped) and view B the whole room,
            every object and point. None: two partial views (`keep` ranges of
            :func:`partial_rescan`).
        swap: with `second`, view A is made from the second scan and view B
            from `xyz` (so that both scans serve as the frame).
    """
    rng = np.random.default_rng([seed, trial])
    sig_rng = np.random.default_rng([seed, 10**6])
    if second is not None:
        names = second.names
    all_ids = np.unique(instance_ids)
    if second is not None:
        all_ids = np.union1d(all_ids, np.unique(second.instance_ids))
    objects = sorted(int(i) for i in all_ids if i != 0)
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

    scan0 = scan1 = (np.asarray(xyz, dtype=np.float64), np.asarray(instance_ids))
    if second is not None:
        scan1 = (second.xyz, second.instance_ids)
        if swap:
            scan0, scan1 = scan1, scan0
    if crop is None:
        p0, i0 = partial_rescan(*scan0, rng)
        p1, i1 = partial_rescan(*scan1, rng)
    else:
        if not 0.0 < crop <= 1.0:
            raise ValueError(f"crop {crop}: a share of the room in (0, 1]")
        p0, i0 = partial_rescan(*scan0, rng, keep=(crop, crop))
        p1, i1 = scan1
    T = random_motion(rng, max_translation)
    p0 = apply(np.linalg.inv(T), p0)  # A's own frame
    g0, g1 = view(p0, i0), view(p1, i1)
    where = {n: j for j, n in enumerate(g1.ids)}
    gt = np.array([where.get(n, -1) for n in g0.ids], dtype=np.int64)
    return RescanPair(g0, g1, T, gt, p0, i0, p1, i1)
