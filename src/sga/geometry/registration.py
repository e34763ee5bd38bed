"""Point-cloud registration (open3d) and its metrics. P: points, C: correspondences.

Global registration by FPFH features + RANSAC (or RANSAC on nearest-neighbour point
correspondences), refined by point-to-point ICP, as OpenSGA uses to align scans of the
same scene (Section 5.2, Appendix A) and for the downstream registration of the
appendix: instance-guided variants `one2one_fpfh` (FPFH matched within each matched
instance pair, correspondences pooled) and `cropped_fpfh` (FPFH on the region that
encloses the matched instances). All transforms map source points onto the target:
`x_target = T @ x_source`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sga.data.errors import DataError
from sga.geometry.pointcloud import _o3d, as_points, to_o3d, voxel_downsample
from sga.geometry.rigid import apply

VOXEL = 0.05  # metres: registration voxel
RANSAC_MAX_ITERATION = 100_000
METHODS = ("points", "fpfh", "kiss")  # global: no correspondences
KISS_VOXEL_FACTOR = 2.0  # KISS-Matcher's voxel, relative to the registration voxel
# the final refinement: open3d point-to-point ICP, or small_gicp's GICP (the
# optional package small-gicp; correspondences up to GICP_DISTANCE_FACTOR x the
# ICP threshold): python bench/bench_registration.py --icp compares them
ICP_BACKENDS = ("open3d", "small_gicp")
GICP_DISTANCE_FACTOR = 2.0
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
#: (RTE metres, RRE degrees) success thresholds of the paper's tables.
SUCCESS_THRESHOLDS: tuple[tuple[float, float], ...] = (
    (0.5, 5.0),
    (1.0, 10.0),
    (2.0, 15.0),
)


@dataclass
class Registration:
    """Result of a registration.

    Attributes:
        transformation: `[4, 4]` float64, maps source onto target.
        fitness: inlier fraction of the (downsampled) source at the ICP threshold.
        inlier_rmse: RMSE of the inlier correspondences (metres).
        time_s: wall time of the whole call (seconds).
        method: method name.
        num_correspondences: putative correspondences handed to RANSAC.
        info: extra plain details (e.g. cropped point counts).
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    time_s: float
    method: str = "fpfh"
    num_correspondences: int = 0
    info: dict = field(default_factory=dict)


def _prepare(xyz: np.ndarray, voxel: float, name: str):
    """Downsample and estimate normals; returns an open3d cloud."""
    o3d = _o3d()
    pts = as_points(xyz, name)
    if len(pts) < 3:
        raise DataError(f"{len(pts)} points, registration needs at least 3", field=name)
    pcd = to_o3d(pts).voxel_down_sample(voxel)
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30)
    )
    return pcd


def _fpfh(pcd, voxel: float):
    """FPFH features (33-d) of a cloud with normals."""
    o3d = _o3d()
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )


def _fpfh_correspondences(
    src, tgt, voxel: float, max_keypoints: int | None, seed: int
) -> np.ndarray:
    """Mutual FPFH matches `[C, 2]` between two prepared clouds (indices into
    src, tgt)."""
    f0 = np.asarray(_fpfh(src, voxel).data).T
    f1 = np.asarray(_fpfh(tgt, voxel).data).T
    return _mutual_feature_matches(f0, f1, max_keypoints, seed)


def _mutual_feature_matches(
    f0: np.ndarray, f1: np.ndarray, max_keypoints: int | None = None, seed: int = 0
) -> np.ndarray:
    """Mutual nearest neighbours in feature space `[C, 2]` (rows of f0, rows of f1).

    With `max_keypoints`, only a seeded random subset of the rows of `f0` is
    queried (the mutual check still runs against all of `f0`), which bounds the
    cost of exact nearest neighbours in 33-d FPFH space.
    """
    from scipy.spatial import cKDTree

    if len(f0) == 0 or len(f1) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    i = np.arange(len(f0))
    if max_keypoints is not None and len(f0) > max_keypoints:
        rng = np.random.default_rng(seed)
        i = np.sort(rng.choice(len(f0), size=max_keypoints, replace=False))
    _, n01 = cKDTree(f1).query(f0[i], k=1)
    uniq, inv = np.unique(n01, return_inverse=True)
    _, n10 = cKDTree(f0).query(f1[uniq], k=1)
    keep = n10[inv] == i
    return np.stack([i[keep], n01[keep]], axis=1).astype(np.int64)


def _ransac_on_correspondences(
    src, tgt, corr: np.ndarray, voxel: float, max_iteration: int, confidence: float
):
    """RANSAC rigid fit on given correspondences `[C, 2]`; returns a 4x4."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    if len(corr) < 3:
        return np.eye(4)
    dist = 1.5 * voxel
    res = reg.registration_ransac_based_on_correspondence(
        src,
        tgt,
        o3d.utility.Vector2iVector(corr.astype(np.int32)),
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(dist),
        ],
        reg.RANSACConvergenceCriteria(max_iteration, confidence),
    )
    return np.asarray(res.transformation)


def _icp(src, tgt, init: np.ndarray, threshold: float, iterations: int):
    """Point-to-point ICP; returns the open3d result."""
    reg = _o3d().pipelines.registration
    return reg.registration_icp(
        src,
        tgt,
        threshold,
        init,
        reg.TransformationEstimationPointToPoint(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )


def _nn_correspondences(src, tgt) -> np.ndarray:
    """Each source point paired with its nearest target point at the identity."""
    from scipy.spatial import cKDTree

    s, t = np.asarray(src.points), np.asarray(tgt.points)
    _, j = cKDTree(t).query(s, k=1)
    return np.stack([np.arange(len(s)), j], axis=1).astype(np.int64)


def register(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    method: str = "fpfh",
    voxel: float = VOXEL,
    *,
    seed: int = 0,
    max_iteration: int = RANSAC_MAX_ITERATION,
    confidence: float = 0.999,
    icp: bool = True,
    icp_threshold: float | None = None,
    icp_iterations: int = 50,
    init: np.ndarray | None = None,
    max_keypoints: int | None = 5000,
    icp_backend: str = "open3d",
) -> Registration:
    """Global registration of two point clouds, refined by ICP.

    Args:
        source_xyz: source points `[P0, 3]`.
        target_xyz: target points `[P1, 3]`.
        method: `"fpfh"` (FPFH mutual-nearest features + RANSAC), `"kiss"`
            (KISS-Matcher, the optional package kiss-matcher: faster-PFH
            features, graduated non-convexity; voxel `KISS_VOXEL_FACTOR` x
            `voxel`) or `"points"`
            (RANSAC on nearest-neighbour point pairs at the initial pose, no
            features).
        voxel: downsampling voxel (metres); FPFH radius 5x, RANSAC distance 1.5x.
        seed: open3d random seed (RANSAC is deterministic for a seed up to the
            order of its parallel iterations).
        max_iteration: RANSAC iterations.
        confidence: RANSAC early-stop confidence.
        icp: refine with ICP.
        icp_threshold: ICP correspondence distance (default `voxel`).
        icp_iterations: ICP iterations.
        init: initial source-to-target transform `[4, 4]` applied before `"points"`.
        max_keypoints: source points (seeded random subset) that seek a
            correspondence; None = all (exact 33-d nearest neighbours are slow).
        icp_backend: `"open3d"` (point-to-point ICP) or `"small_gicp"` (GICP of
            the optional package small-gicp, one thread), see
            :data:`ICP_BACKENDS`.

    Returns:
        A :class:`Registration` (fitness/RMSE of the final ICP, or of the RANSAC
        result without ICP, at `icp_threshold`).
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r}, expected one of {METHODS}")
    _check_backend(icp_backend)
    t0 = time.perf_counter()
    o3d = _o3d()
    o3d.utility.random.seed(int(seed))
    src, tgt = (
        _prepare(source_xyz, voxel, "source_xyz"),
        _prepare(target_xyz, voxel, "target_xyz"),
    )
    T0 = np.eye(4) if init is None else _check_T(init, "init")
    if method == "fpfh":
        corr = _fpfh_correspondences(src, tgt, voxel, max_keypoints, seed)
        T = _ransac_on_correspondences(src, tgt, corr, voxel, max_iteration, confidence)
    elif method == "kiss":
        T, n = _kiss(source_xyz, target_xyz, KISS_VOXEL_FACTOR * voxel)
        corr = np.zeros((n, 2), dtype=np.int64)  # counted only
    else:
        moved = o3d.geometry.PointCloud(src).transform(T0)
        corr = _nn_correspondences(moved, tgt)
        if max_keypoints is not None and len(corr) > max_keypoints:
            rng = np.random.default_rng(seed)
            corr = corr[np.sort(rng.choice(len(corr), max_keypoints, replace=False))]
        T = _ransac_on_correspondences(src, tgt, corr, voxel, max_iteration, confidence)
        if len(corr) < 3:
            T = T0
    return _finish(
        src,
        tgt,
        T,
        method,
        len(corr),
        t0,
        icp,
        icp_threshold or voxel,
        icp_iterations,
        backend=icp_backend,
    )


def _check_backend(backend: str) -> None:
    if backend not in ICP_BACKENDS:
        raise ValueError(f"icp_backend {backend!r}, expected one of {ICP_BACKENDS}")


def _gicp(src, tgt, init: np.ndarray, threshold: float, iterations: int) -> np.ndarray:
    """small_gicp's GICP on the downsampled clouds; the source-to-target `[4, 4]`."""
    try:
        import small_gicp
    except ImportError as e:
        raise ImportError(
            "icp_backend='small_gicp' needs the optional package small-gicp "
            f"(pip install small-gicp): {e}"
        ) from e
    res = small_gicp.align(
        np.asarray(tgt.points, dtype=np.float64),
        np.asarray(src.points, dtype=np.float64),
        np.asarray(init, dtype=np.float64),
        registration_type="GICP",
        downsampling_resolution=threshold,
        max_correspondence_distance=GICP_DISTANCE_FACTOR * threshold,
        num_threads=1,
        max_iterations=iterations,
    )
    return np.asarray(res.T_target_source, dtype=np.float64)


def _kiss(source_xyz: np.ndarray, target_xyz: np.ndarray, voxel: float):
    """KISS-Matcher's global estimate `[4, 4]` and its final correspondence count
    (identity and 0 when it finds no valid solution)."""
    try:
        import kiss_matcher
    except ImportError as e:
        raise ImportError(
            "method='kiss' needs the optional package kiss-matcher "
            f"(pip install kiss-matcher): {e}"
        ) from None
    matcher = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(voxel_size=voxel))
    sol = matcher.estimate(
        as_points(source_xyz, "source_xyz").astype(np.float32),
        as_points(target_xyz, "target_xyz").astype(np.float32),
    )
    T = np.eye(4)
    if sol.valid:
        T[:3, :3] = np.asarray(sol.rotation, dtype=np.float64)
        T[:3, 3] = np.asarray(sol.translation, dtype=np.float64).reshape(3)
    return T, len(matcher.get_final_correspondences()) if sol.valid else 0


def _finish(
    src,
    tgt,
    T: np.ndarray,
    method: str,
    ncorr: int,
    t0: float,
    icp: bool,
    thr: float,
    iterations: int,
    info: dict | None = None,
    backend: str = "open3d",
) -> Registration:
    """Optional ICP (`backend` of :data:`ICP_BACKENDS`), then package a
    Registration; fitness and RMSE are open3d's at `thr` for either backend."""
    reg = _o3d().pipelines.registration
    if icp and backend == "open3d":
        res = _icp(src, tgt, T, thr, iterations)
    elif icp:
        res = reg.evaluate_registration(
            src, tgt, thr, _gicp(src, tgt, T, thr, iterations)
        )
    else:
        res = reg.evaluate_registration(src, tgt, thr, T)
    return Registration(
        transformation=np.asarray(res.transformation, dtype=np.float64).copy(),
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        time_s=time.perf_counter() - t0,
        method=method,
        num_correspondences=int(ncorr),
        info=dict(info or {}),
    )


def refine_icp(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    init: np.ndarray,
    voxel: float = VOXEL,
    iterations: int = 50,
    backend: str = "open3d",
) -> Registration:
    """ICP from `init` on the `voxel`-downsampled clouds (threshold `voxel`), as
    the last step of every method here; `backend` of :data:`ICP_BACKENDS`."""
    _check_backend(backend)
    t0 = time.perf_counter()
    src = _prepare(source_xyz, voxel, "source_xyz")
    tgt = _prepare(target_xyz, voxel, "target_xyz")
    return _finish(
        src, tgt, init, "icp", 0, t0, True, voxel, iterations, backend=backend
    )


def _check_T(T: np.ndarray, name: str) -> np.ndarray:
    """A finite rigid 4x4 as float64."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise DataError("expected a finite 4x4 matrix", field=name)
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise DataError("rotation part is not a proper rotation", field=name)
    return M


def evaluate_registration(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    transformation: np.ndarray,
    thresholds: Sequence[float] = (0.05, 0.10),
    voxel: float | None = 0.02,
) -> dict[float, dict[str, float]]:
    """Fitness, inlier RMSE and overlap ratio at each distance threshold.

    As in the paper's registration-quality table: `fitness` = fraction of (moved)
    source points with a target point within the threshold, `inlier_rmse` = RMSE
    of those distances, `overlap` = fraction of target points with a source point
    within the threshold.

    Args:
        source_xyz: `[P0, 3]`.
        target_xyz: `[P1, 3]`.
        transformation: source-to-target `[4, 4]`.
        thresholds: distance thresholds (metres).
        voxel: downsample both clouds first (None = use all points).

    Returns:
        threshold -> {"fitness", "inlier_rmse", "overlap"}.
    """
    T = _check_T(transformation, "transformation")
    s, t = as_points(source_xyz, "source_xyz"), as_points(target_xyz, "target_xyz")
    if voxel:
        s, t = voxel_downsample(s, voxel), voxel_downsample(t, voxel)
    s = apply(T, s)
    # distances beyond the largest threshold only need to be known as such (inf):
    # a bounded query prunes most of the tree when the clouds are far apart
    bound = max(map(float, thresholds), default=0.0)
    d_st = _nearest(t, s, bound)
    d_ts = _nearest(s, t, bound)
    out: dict[float, dict[str, float]] = {}
    for thr in thresholds:
        inl = d_st <= thr
        out[float(thr)] = {
            "fitness": float(inl.mean()) if len(s) else 0.0,
            "inlier_rmse": float(np.sqrt((d_st[inl] ** 2).mean()))
            if inl.any()
            else 0.0,
            "overlap": float((d_ts <= thr).mean()) if len(t) else 0.0,
        }
    return out


def _nearest(ref: np.ndarray, query: np.ndarray, bound: float) -> np.ndarray:
    """Distance from each `query` point to its nearest `ref` point, `inf` where
    none lies within `bound`."""
    from scipy.spatial import cKDTree

    if not len(ref):
        return np.full(len(query), np.inf)
    return cKDTree(ref).query(query, k=1, distance_upper_bound=bound)[0]


def rre_deg(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Relative rotation error (degrees) between two transforms `[4, 4]`."""
    R = np.asarray(T_est, np.float64)[:3, :3].T @ np.asarray(T_gt, np.float64)[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def rte_m(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Relative translation error (metres) between two transforms `[4, 4]`."""
    d = np.asarray(T_est, np.float64)[:3, 3] - np.asarray(T_gt, np.float64)[:3, 3]
    return float(np.linalg.norm(d))


def registration_metrics(
    T_est: Sequence[np.ndarray],
    T_gt: Sequence[np.ndarray],
    times: Sequence[float] | None = None,
    thresholds: Sequence[tuple[float, float]] = SUCCESS_THRESHOLDS,
) -> dict[str, float]:
    """Success rate, and mean RRE/RTE of the successes, per (RTE, RRE) threshold.

    Returns:
        keys `sr@{rte}m_{rre}deg`, `rre@...`, `rte@...` (NaN where no success),
        `time_s` (mean, when `times` is given) and `n`.
    """
    if len(T_est) != len(T_gt):
        raise DataError(
            f"{len(T_est)} estimates for {len(T_gt)} ground truths", field="T_gt"
        )
    rre = np.array([rre_deg(a, b) for a, b in zip(T_est, T_gt, strict=True)])
    rte = np.array([rte_m(a, b) for a, b in zip(T_est, T_gt, strict=True)])
    out: dict[str, float] = {"n": float(len(rre))}
    for t_thr, r_thr in thresholds:
        key = f"{t_thr:g}m_{r_thr:g}deg"
        ok = (rte <= t_thr) & (rre <= r_thr)
        out[f"sr@{key}"] = float(ok.mean()) if len(ok) else 0.0
        out[f"rre@{key}"] = float(rre[ok].mean()) if ok.any() else float("nan")
        out[f"rte@{key}"] = float(rte[ok].mean()) if ok.any() else float("nan")
    if times is not None:
        out["time_s"] = float(np.mean(times)) if len(times) else 0.0
    return out


def _instance_points(xyz: np.ndarray, ids: np.ndarray, wanted) -> dict:
    """Points of each wanted instance id."""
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
    ps = _instance_points(s, sid, {a for a, _ in prs})
    pt = _instance_points(t, tid, {b for _, b in prs})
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
