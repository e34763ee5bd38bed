"""A user's point cloud beside its scene graph, read strictly. P: points.

A cloud is ``.npy`` `[P, 3]` (xyz) or `[P, 4]` (xyz + the node id each point
belongs to, 0 = none), or ``.ply`` / ``.pcd`` read by open3d (xyz only, headers
checked first: :mod:`sga.data.safe_files`), in the frame of its graph.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_files import CLOUD_MAX_BYTES, check_pcd, check_ply, read_npy

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


def read_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points `[P, 3]` float64 and node ids `[P]` (str, "" = none) or None.

    Raises:
        DataError: naming the file and what is wrong (suffix, shape, values).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise DataError(
            f"unknown cloud format {suffix!r} (use one of {CLOUD_SUFFIXES})", path=path
        )
    if not path.exists():
        raise DataError("cloud file not found", path=path)
    if suffix == ".npy":
        a = read_npy(path, max_bytes=CLOUD_MAX_BYTES)  # header checked first
        if a.ndim != 2 or a.shape[1] not in (3, 4) or a.dtype.kind not in "iuf":
            raise DataError(
                f"expected a numeric [P, 3] or [P, 4] array, got {a.dtype} {a.shape}",
                path=path,
            )
        ids = None
        if a.shape[1] == 4:
            ids = _node_ids(a[:, 3], path)
        xyz = a[:, :3].astype(np.float64)
        if not np.isfinite(xyz).all():
            raise DataError("non-finite values", path=path)
    else:
        (check_ply if suffix == ".ply" else check_pcd)(path)  # before open3d
        import open3d  # slow to import: only for .ply / .pcd

        pcd = open3d.io.read_point_cloud(str(path))
        xyz = np.asarray(pcd.points, dtype=np.float64)
        if not np.isfinite(xyz).all():
            raise DataError("non-finite values", path=path)
        ids = None
    if len(xyz) < 3:
        raise DataError(f"{len(xyz)} points: a cloud needs at least 3", path=path)
    return xyz, ids


def _node_ids(col: np.ndarray, path: Path) -> np.ndarray:
    """Column 4 of a `[P, 4]` cloud as node-id strings ("" for 0): exact
    non-negative integers that fit int64 (as floats: below 2^53, where every
    integer is exact)."""
    if col.dtype.kind == "f":
        if not np.isfinite(col).all() or (col != np.round(col)).any():
            raise DataError("column 4 must hold integer node ids", path=path)
        if col.size and (col.min() < 0 or col.max() >= 2.0**53):
            raise DataError(
                "column 4 must hold node ids in 0..2^53 - 1 (larger ones are not "
                "exact as floats: store the cloud as int64)",
                path=path,
            )
        col = col.astype(np.int64)
    elif col.dtype.kind == "u":
        if col.size and col.max() > np.iinfo(np.int64).max:
            raise DataError("column 4 has node ids beyond int64", path=path)
        col = col.astype(np.int64)
    if col.size and col.min() < 0:
        raise DataError("column 4 must hold non-negative node ids", path=path)
    return np.where(col > 0, col.astype(str), "")
