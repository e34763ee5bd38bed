"""Cross-scan instance association by voxel 3D IoU + label consistency. Ka, Kb, P.

OpenSGA Section 5.2: after registering two scans of a scene, an instance of scan A
and one of scan B are the same object when their voxel-level 3D IoU (after moving
A into B's frame) is high and their labels agree; pairs are chosen one-to-one by
maximum total IoU (Hungarian).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sga.data.errors import DataError
from sga.geometry.instance_geometry import IOU_VOXEL, _as_void, as_points, voxel_keys
from sga.geometry.rigid import apply

MIN_IOU = 0.1  # smallest voxel IoU of an associated instance pair


def _transform(xyz: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    """Apply a 4x4 to `[P, 3]` points."""
    p = as_points(xyz)
    if T is None:
        return p
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise DataError("expected a finite 4x4 matrix", field="transformation")
    return apply(M, p)


def iou_matrix(
    clouds_a: Mapping[str, np.ndarray],
    clouds_b: Mapping[str, np.ndarray],
    voxel: float = IOU_VOXEL,
) -> tuple[list[str], list[str], np.ndarray]:
    """Voxel 3D IoU between every instance of A and of B (same frame).

    Returns:
        (ids of A, ids of B, IoU `[Ka, Kb]`).
    """
    ia, ib = list(clouds_a), list(clouds_b)
    ka = [_as_void(voxel_keys(clouds_a[i], voxel)) for i in ia]
    kb = [_as_void(voxel_keys(clouds_b[i], voxel)) for i in ib]
    lo_a = [as_points(clouds_a[i]).min(0) if len(clouds_a[i]) else None for i in ia]
    hi_a = [as_points(clouds_a[i]).max(0) if len(clouds_a[i]) else None for i in ia]
    lo_b = [as_points(clouds_b[i]).min(0) if len(clouds_b[i]) else None for i in ib]
    hi_b = [as_points(clouds_b[i]).max(0) if len(clouds_b[i]) else None for i in ib]
    iou = np.zeros((len(ia), len(ib)))
    for r in range(len(ia)):
        if lo_a[r] is None:
            continue
        for c in range(len(ib)):
            if lo_b[c] is None:
                continue
            # boxes (grown by a voxel) must overlap to share a voxel
            if np.any(lo_a[r] > hi_b[c] + voxel) or np.any(lo_b[c] > hi_a[r] + voxel):
                continue
            inter = np.intersect1d(ka[r], kb[c], assume_unique=True).size
            if inter:
                iou[r, c] = inter / (len(ka[r]) + len(kb[c]) - inter)
    return ia, ib, iou


def associate_instances(
    clouds_a: Mapping[int | str, np.ndarray],
    clouds_b: Mapping[int | str, np.ndarray],
    names_a: Mapping[int | str, str] | None = None,
    names_b: Mapping[int | str, str] | None = None,
    transformation: np.ndarray | None = None,
    *,
    voxel: float = IOU_VOXEL,
    min_iou: float = MIN_IOU,
) -> list[tuple[str, str, float]]:
    """Associate instances of two registered scans (one-to-one).

    Args:
        clouds_a: instance id -> points `[P, 3]` of scan A.
        clouds_b: instance id -> points `[P, 3]` of scan B.
        names_a: instance id -> label of A; with `names_b`, pairs must share it.
        names_b: instance id -> label of B.
        transformation: `[4, 4]` moving A into B's frame (None = same frame).
        voxel: IoU voxel size (metres).
        min_iou: pairs below this IoU are dropped.

    Returns:
        `(id_a, id_b, iou)` with ids as str, sorted by decreasing IoU.
    """
    a = {str(k): _transform(v, transformation) for k, v in clouds_a.items()}
    b = {str(k): as_points(v) for k, v in clouds_b.items()}
    ia, ib, iou = iou_matrix(a, b, voxel)
    if not ia or not ib:
        return []
    score = iou.copy()
    if names_a is not None and names_b is not None:
        na = {str(k): v for k, v in names_a.items()}
        nb = {str(k): v for k, v in names_b.items()}
        same = np.array([[na.get(x) == nb.get(y) for y in ib] for x in ia])
        score[~same] = 0.0
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-score)
    out = [
        (ia[r], ib[c], float(score[r, c]))
        for r, c in zip(rows, cols, strict=True)
        if score[r, c] >= min_iou and score[r, c] > 0
    ]
    return sorted(out, key=lambda x: -x[2])
