"""Scene graphs from instance-labelled points. V: points, P: instance points, N: nodes.

OpenSGA Section 5.1, step 4: per instance, clean the points (DBSCAN largest cluster,
statistical outlier removal, 0.02 m voxel grid), fit a PCA oriented bounding box
(centre = node position), normalise its size by the scan's maximum extent (the
paper's f_g), embed the name with SBERT and connect each node to its k nearest
neighbours within a distance threshold.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.data.text import TEXT_DIM, embed_texts
from sga.geometry.instance_geometry import (
    CLEAN_VOXEL,
    as_points,
    clean_instance,
    pca_obb,
)

#: Skip reasons counted in `graph.meta["skipped"]`.
SKIP_TOO_FEW = "too_few_points"
SKIP_DEGENERATE = "degenerate"


def max_extent(xyz: np.ndarray) -> float:
    """Largest side of the axis-aligned bounding box of `[V, 3]` points."""
    pts = as_points(xyz)
    if len(pts) == 0:
        return 0.0
    return float((pts.max(0) - pts.min(0)).max())


def instance_clouds(
    xyz: np.ndarray,
    instance_ids: np.ndarray,
    *,
    ignore_id: int = 0,
    voxel: float = CLEAN_VOXEL,
    dbscan_eps: float = 0.1,
    dbscan_min_points: int = 3,
    sor_neighbors: int = 20,
    sor_std: float = 2.0,
    min_points: int = 10,
) -> tuple[dict[int, np.ndarray], dict[str, list[str]]]:
    """Cleaned points per instance.

    Args:
        xyz: points `[V, 3]` (extra columns such as colour are ignored).
        instance_ids: instance id per point `[V]`; `ignore_id` is skipped.
        ignore_id: id of unannotated points.
        voxel: voxel-grid size of the final downsampling (metres).
        dbscan_eps: DBSCAN neighbourhood radius (metres).
        dbscan_min_points: DBSCAN core-point count.
        sor_neighbors: neighbours of the statistical outlier removal.
        sor_std: standard-deviation ratio of the statistical outlier removal.
        min_points: instances with fewer cleaned points are skipped.

    Returns:
        (instance id -> cleaned points `[P, 3]`, skip reason -> instance ids as str).
    """
    pts = as_points(xyz)
    ins = np.asarray(instance_ids).reshape(-1)
    if len(ins) != len(pts):
        raise DataError(
            f"{len(ins)} instance ids for {len(pts)} points", field="instance_ids"
        )
    ins = ins.astype(np.int64)
    clouds: dict[int, np.ndarray] = {}
    skipped: dict[str, list[str]] = {SKIP_TOO_FEW: [], SKIP_DEGENERATE: []}
    order = np.argsort(ins, kind="stable")
    uniq, start = np.unique(ins[order], return_index=True)
    bounds = np.append(start, len(ins))
    for j, i in enumerate(uniq.tolist()):
        if i == ignore_id:
            continue
        p = pts[order[bounds[j] : bounds[j + 1]]]
        c = (
            clean_instance(
                p, voxel, dbscan_eps, dbscan_min_points, sor_neighbors, sor_std
            )
            if len(p) >= min_points
            else p
        )
        if len(c) < min_points:
            skipped[SKIP_TOO_FEW].append(str(i))
            continue
        clouds[int(i)] = c
    return clouds, skipped


def graph_from_instances(
    clouds: Mapping[int | str, np.ndarray],
    names: Mapping[int | str, str],
    vl: Mapping[int | str, np.ndarray] | None = None,
    *,
    extent: float | None = None,
    text: bool = True,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    min_extent: float = 0.02,
    skipped: Mapping[str, list[str]] | None = None,
    meta: Mapping | None = None,
) -> SceneGraph:
    """Scene graph with one node per instance cloud (PCA box, SBERT text, kNN edges).

    Args:
        clouds: instance id -> points `[P, 3]` (already cleaned).
        names: instance id -> label text.
        vl: optional instance id -> vision-language feature `[Dv]`.
        extent: scan extent that normalises box sizes (default: of all clouds).
        text: embed the names with SBERT (`graph.text` `[N, 384]`); False = None.
        k: neighbours per node of the kNN edges.
        max_dist: longest edge (metres), None = no limit.
        min_extent: floor of a box side, so planar instances get a thin box.
        skipped: earlier skip counts (reason -> ids), extended here.
        meta: extra metadata copied into `graph.meta`.

    Returns:
        A :class:`SceneGraph`, nodes ordered by instance id, with
        `meta["size_norm"]` (`[N][3]` box size / extent, the paper's f_g),
        `meta["max_extent"]`, `meta["skipped"]` and `meta["num_skipped"]`.
        Instances whose points are collinear or coincident are skipped as
        `"degenerate"`.
    """
    skip = {SKIP_TOO_FEW: [], SKIP_DEGENERATE: []}
    for r, ids in (skipped or {}).items():
        skip.setdefault(r, []).extend(str(i) for i in ids)
    ids, labels, pos, size, rot, feats = [], [], [], [], [], []

    def _key(x: int | str) -> tuple[int, int | str]:
        try:
            return (0, int(x))
        except (TypeError, ValueError):
            return (1, str(x))

    for key in sorted(clouds, key=_key):
        if key not in names:
            raise DataError(f"instance {key} has no name", field="names")
        try:
            box = pca_obb(clouds[key], min_extent=min_extent)
        except DataError as e:
            reason = SKIP_TOO_FEW if "points, a box" in str(e) else SKIP_DEGENERATE
            skip[reason].append(str(key))
            continue
        ids.append(str(key))
        labels.append(str(names[key]))
        pos.append(box.centre)
        size.append(box.size)
        rot.append(box.quat)
        if vl is not None:
            if key not in vl:
                raise DataError(
                    f"instance {key} has no vision-language feature", field="vl"
                )
            feats.append(np.asarray(vl[key], dtype=np.float32).reshape(-1))
    if extent is None:
        allp = [as_points(c) for c in clouds.values() if len(c)]
        extent = max_extent(np.concatenate(allp)) if allp else 0.0
    n = len(ids)
    size_t = torch.tensor(np.array(size).reshape(n, 3), dtype=torch.float32)
    text_t = None
    if text:
        text_t = torch.from_numpy(embed_texts(labels).reshape(n, TEXT_DIM))
    info = dict(meta or {})
    info.update(
        max_extent=float(extent),
        size_norm=(size_t / max(extent, 1e-9)).tolist(),
        skipped=skip,
        num_skipped=sum(len(v) for v in skip.values()),
    )
    g = SceneGraph(
        ids=ids,
        names=labels,
        pos=torch.tensor(np.array(pos).reshape(n, 3), dtype=torch.float32),
        vl=None if vl is None else torch.from_numpy(np.stack(feats)) if n else None,
        text=text_t,
        size=size_t,
        rot=torch.tensor(np.array(rot).reshape(n, 4), dtype=torch.float32),
        meta=info,
    )
    g.knn_edges(k=k, max_dist=max_dist)
    return g


def graph_from_labelled_points(
    xyz: np.ndarray,
    instance_ids: np.ndarray,
    names: Mapping[int, str],
    vl: Mapping[int, np.ndarray] | None = None,
    voxel: float = CLEAN_VOXEL,
    *,
    ignore_id: int = 0,
    dbscan_eps: float = 0.1,
    min_points: int = 10,
    text: bool = True,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    return_points: bool = False,
    meta: Mapping | None = None,
) -> SceneGraph | tuple[SceneGraph, dict[str, np.ndarray]]:
    """Scene graph of a scan from per-point instance ids (see module docstring).

    Args:
        xyz: scan points `[V, 3]`.
        instance_ids: instance id per point `[V]` (`ignore_id` = unannotated).
        names: instance id -> label text (e.g. :func:`sga.geometry.instance_names`).
        vl: optional instance id -> vision-language feature `[Dv]`.
        voxel: voxel size of the instance downsampling (metres).
        ignore_id: unannotated instance id, skipped.
        dbscan_eps: DBSCAN radius of the largest-cluster filter (metres).
        min_points: instances with fewer cleaned points are skipped.
        text: embed names with SBERT.
        k: neighbours per node of the kNN edges.
        max_dist: longest edge (metres).
        return_points: also return the cleaned instance clouds.
        meta: extra metadata for `graph.meta`.

    Returns:
        The graph (node ids = instance ids as str; size normalised by the scan's
        maximum extent in `meta["size_norm"]`), and with `return_points` the dict
        node id -> cleaned points `[P, 3]`.
    """
    pts = as_points(xyz)
    clouds, skipped = instance_clouds(
        pts,
        instance_ids,
        ignore_id=ignore_id,
        voxel=voxel,
        dbscan_eps=dbscan_eps,
        min_points=min_points,
    )
    g = graph_from_instances(
        clouds,
        names,
        vl,
        extent=max_extent(pts),
        text=text,
        k=k,
        max_dist=max_dist,
        skipped=skipped,
        meta=meta,
        min_extent=voxel,
    )
    if return_points:
        return g, {i: clouds[int(i)] for i in g.ids}
    return g
