"""Registration guided by matched instances (the paper's appendix, "Downstream Task:
Point Cloud Registration"): `one2one_fpfh` (FPFH matched within each matched
instance pair, correspondences pooled) and `cropped_fpfh` (FPFH on the region
that encloses the matched instances). P: points, K: matched instances.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sga.data.errors import DataError
from sga.geometry.instance_geometry import _o3d, as_points, to_o3d
from sga.geometry.registration.features import (
    RANSAC_MAX_ITERATION,
    VOXEL,
    Registration,
    _fpfh_correspondences,
    _prepare,
    _ransac_on_correspondences,
)
from sga.geometry.registration.global_registration import METHODS, register
from sga.geometry.registration.refine import _finish

INSTANCE_METHODS = ("points", "fpfh", "one2one_fpfh", "cropped_fpfh")


METHOD_LABELS = {
    "points": "Global Points",
    "fpfh": "Global FPFH",
    "one2one_fpfh": "One2One FPFH",
    "cropped_fpfh": "Cropped FPFH",
    "kiss": "Global KISS-Matcher",
}


#: correspondence sources of the downstream registration: the ground truth (an
#: upper bound) and the global methods' stand-in (they use no correspondences)
GT_SOURCE = "gt"


GLOBAL_SOURCE = "global"


def instance_points(xyz: np.ndarray, ids: np.ndarray, wanted) -> dict:
    """Points `[n, 3]` of each wanted instance id that has any (by id)."""
    out = {}
    for w in wanted:
        m = ids == w
        if m.any():
            out[w] = xyz[m]
    return out


def _crop(xyz: np.ndarray, inside: np.ndarray, margin: float) -> np.ndarray:
    """Points of `xyz` inside the axis-aligned box around `inside`, plus a margin."""
    lo, hi = inside.min(0) - margin, inside.max(0) + margin
    return xyz[np.all((xyz >= lo) & (xyz <= hi), axis=1)]


def register_with_instances(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    source_instance_ids: np.ndarray,
    target_instance_ids: np.ndarray,
    pairs: Sequence[tuple[int | str, int | str]],
    method: str = "cropped_fpfh",
    voxel: float = VOXEL,
    *,
    margin: float = 0.2,
    seed: int = 0,
    max_iteration: int = RANSAC_MAX_ITERATION,
    confidence: float = 0.999,
    icp_iterations: int = 50,
    max_keypoints: int | None = 5000,
) -> Registration:
    """Registration guided by matched instances (the paper's downstream task).

    Args:
        source_xyz: `[P0, 3]`.
        target_xyz: `[P1, 3]`.
        source_instance_ids: instance id per source point `[P0]`.
        target_instance_ids: instance id per target point `[P1]`.
        pairs: matched (source id, target id) instance pairs (predicted or GT).
        method: `"points"` / `"fpfh"` (global, pairs unused), `"one2one_fpfh"`
            (FPFH mutual matches inside each instance pair, pooled, one RANSAC),
            `"cropped_fpfh"` (FPFH + RANSAC on the axis-aligned regions enclosing
            the matched instances of each cloud, plus `margin`).
        voxel: downsampling voxel (metres).
        margin: crop margin (metres) of `cropped_fpfh`.
        seed: open3d random seed.
        max_iteration: RANSAC iterations.
        confidence: RANSAC confidence.
        icp_iterations: ICP iterations (threshold `voxel`; on the crops for
            `cropped_fpfh`, on the full clouds otherwise).
        max_keypoints: source points that seek a correspondence (per instance
            pair for `one2one_fpfh`); None = all.

    Returns:
        A :class:`Registration`. Without usable pairs the instance methods return
        the identity with `info["reason"]` set (counted as a failure by metrics).
    """
    if method not in INSTANCE_METHODS:
        raise ValueError(f"method {method!r}, expected one of {INSTANCE_METHODS}")
    if method in METHODS:
        return register(
            source_xyz,
            target_xyz,
            method,
            voxel,
            seed=seed,
            max_iteration=max_iteration,
            confidence=confidence,
            icp_iterations=icp_iterations,
            max_keypoints=max_keypoints,
        )
    t0 = time.perf_counter()
    o3d = _o3d()
    o3d.utility.random.seed(int(seed))
    s, t = as_points(source_xyz, "source_xyz"), as_points(target_xyz, "target_xyz")
    sid = np.asarray(source_instance_ids).reshape(-1)
    tid = np.asarray(target_instance_ids).reshape(-1)
    if len(sid) != len(s) or len(tid) != len(t):
        raise DataError(
            "one instance id per point expected",
            field="source_instance_ids"
            if len(sid) != len(s)
            else "target_instance_ids",
        )
    sid, tid = sid.astype(str), tid.astype(str)
    prs = [(str(a), str(b)) for a, b in pairs]
    ps = instance_points(s, sid, {a for a, _ in prs})
    pt = instance_points(t, tid, {b for _, b in prs})
    prs = [(a, b) for a, b in prs if a in ps and b in pt]
    if not prs:
        src, tgt = _prepare(s, voxel, "source_xyz"), _prepare(t, voxel, "target_xyz")
        return _finish(
            src,
            tgt,
            np.eye(4),
            method,
            0,
            t0,
            False,
            voxel,
            0,
            {"reason": "no matched instance with points"},
        )
    problem = _InstanceProblem(
        s,
        t,
        ps,
        pt,
        prs,
        voxel,
        margin,
        seed,
        max_iteration,
        confidence,
        icp_iterations,
        max_keypoints,
        t0,
    )
    return _INSTANCE_REGISTRATIONS[method](problem)


@dataclass
class _InstanceProblem:
    """Clouds, matched instances' points and settings of one instance-guided call."""

    s: np.ndarray  # [P0, 3] source
    t: np.ndarray  # [P1, 3] target
    ps: dict[str, np.ndarray]  # source instance id -> its points
    pt: dict[str, np.ndarray]  # target instance id -> its points
    pairs: list[tuple[str, str]]  # matched (source id, target id), both with points
    voxel: float
    margin: float
    seed: int
    max_iteration: int
    confidence: float
    icp_iterations: int
    max_keypoints: int | None
    t0: float  # start time (perf_counter)


def _cropped_fpfh(p: _InstanceProblem) -> Registration:
    """FPFH + RANSAC on the regions enclosing the matched instances (+ margin)."""
    cs = _crop(p.s, np.concatenate([p.ps[a] for a, _ in p.pairs]), p.margin)
    ct = _crop(p.t, np.concatenate([p.pt[b] for _, b in p.pairs]), p.margin)
    src, tgt = _prepare(cs, p.voxel, "source_xyz"), _prepare(ct, p.voxel, "target_xyz")
    corr = _fpfh_correspondences(src, tgt, p.voxel, p.max_keypoints, p.seed)
    T = _ransac_on_correspondences(
        src, tgt, corr, p.voxel, p.max_iteration, p.confidence
    )
    return _finish(
        src,
        tgt,
        T,
        "cropped_fpfh",
        len(corr),
        p.t0,
        True,
        p.voxel,
        p.icp_iterations,
        {"source_points": len(cs), "target_points": len(ct)},
    )


def _one2one_fpfh(p: _InstanceProblem) -> Registration:
    """FPFH mutual matches inside each instance pair, pooled, one RANSAC."""
    srcs, tgts, corrs, off_s, off_t = [], [], [], 0, 0
    for a, b in p.pairs:
        if len(p.ps[a]) < 3 or len(p.pt[b]) < 3:
            continue
        pa = _prepare(p.ps[a], p.voxel, "source_xyz")
        pb = _prepare(p.pt[b], p.voxel, "target_xyz")
        c = _fpfh_correspondences(pa, pb, p.voxel, p.max_keypoints, p.seed)
        srcs.append(np.asarray(pa.points))
        tgts.append(np.asarray(pb.points))
        corrs.append(c + [off_s, off_t])
        off_s, off_t = off_s + len(pa.points), off_t + len(pb.points)
    corr = np.concatenate(corrs) if corrs else np.zeros((0, 2), np.int64)
    src_all = to_o3d(np.concatenate(srcs) if srcs else np.zeros((0, 3)))
    tgt_all = to_o3d(np.concatenate(tgts) if tgts else np.zeros((0, 3)))
    T = _ransac_on_correspondences(
        src_all, tgt_all, corr, p.voxel, p.max_iteration, p.confidence
    )
    src = _prepare(p.s, p.voxel, "source_xyz")
    tgt = _prepare(p.t, p.voxel, "target_xyz")
    return _finish(
        src,
        tgt,
        T,
        "one2one_fpfh",
        len(corr),
        p.t0,
        True,
        p.voxel,
        p.icp_iterations,
        {"pairs_used": len(corrs)},
    )


# instance-guided methods by name (the global ones go through :func:`register`)
_INSTANCE_REGISTRATIONS = {"cropped_fpfh": _cropped_fpfh, "one2one_fpfh": _one2one_fpfh}
