"""The released ScanNet-SG layout: split folders, pair pickles and their samples,
``meta_data.json``. N: nodes.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.io.json_files import (
    _is_number,
    _kind,
    read_json,
)
from sga.data.safe_pickle import load_plain_pickle

SPLITS = ("training", "validation", "test")  # the released split folders


PICKLE_NAME = re.compile(
    r"data_list_(?P<kind>[a-z_]+?)_matching_(?P<a>\d+)_(?P<b>\d+)\.pkl$"
)


def pickle_name(kind: str, a: int | str, b: int | str) -> str:
    """The released file name of a pair pickle (see :data:`PICKLE_NAME`)."""
    return f"data_list_{kind}_matching_{a}_{b}.pkl"


def released_side(
    pos: np.ndarray,
    vl: np.ndarray,
    text: np.ndarray,
    size: np.ndarray,
    lo: np.ndarray,
    scale: float,
    side: str,
) -> dict[str, np.ndarray]:
    """One graph as the released fields of side `side` ("0"/"1"), as the dataset's
    own code writes them: positions ``(p - lo) / scale`` and box sizes
    ``clip(size / scale, 0, 1)`` in float64, VL features float64, text float32."""
    return {
        f"keypoints{side}": (np.asarray(pos, np.float64) - lo) / scale,
        f"descriptors{side}": np.asarray(vl, np.float64),
        f"bbox{side}": np.clip(np.asarray(size, np.float64) / scale, 0, 1),
        f"text_embedding{side}": np.asarray(text, np.float32),
    }


def load_scannet_sg_pickle(path: str | os.PathLike) -> list[dict]:
    """Load a released ScanNet-SG pair pickle (a list of plain dicts), safely."""
    data = load_plain_pickle(path)
    if not isinstance(data, list):
        raise DataError(
            f"expected a list of samples, got {type(data).__name__}", path=path
        )
    for i, s in enumerate(data):
        if not isinstance(s, dict):
            raise DataError(
                f"expected a dict, got {type(s).__name__}", path=path, sample=i
            )
    return data


PAIR_KEYS = ("keypoints", "descriptors", "text_embedding", "bbox")


def read_meta_data(root: str | os.PathLike) -> dict:
    """Read `meta_data/meta_data.json`; adds `scale` (metres per unit) when absent.

    A missing file means scale 1 (positions already in metres).

    Raises:
        DataError: naming the file and field for unreadable or non-UTF-8 bytes,
            a document that is not an object, ranges that are not two numbers,
            or a scale that is not a positive finite number.
    """
    path = Path(root) / "meta_data" / "meta_data.json"
    if not path.exists():
        return {"scale": 1.0}
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise DataError(f"expected a JSON object, got {_kind(meta)}", path=path)
    if "scale" not in meta:
        spans = []
        for a in "xyz":
            r = meta.get(a)
            if (
                not isinstance(r, list)
                or len(r) != 2
                or not all(_is_number(v) for v in r)
            ):
                raise DataError(
                    "needs a scale or x/y/z ranges [min, max] of numbers",
                    path=path,
                    field=a,
                )
            spans.append(float(r[1]) - float(r[0]))
        meta["scale"] = max(spans)
    scale = meta["scale"]
    if not _is_number(scale) or not np.isfinite(scale) or scale <= 0:
        raise DataError(
            f"must be a positive number, got {str(scale)[:40]!r}",
            path=path,
            field="scale",
        )
    meta["scale"] = float(scale)
    return meta


def check_sample(s: dict, path: str | os.PathLike, i: int) -> dict[str, np.ndarray]:
    """Validate one released pair dict; return its arrays (float32/int64).

    Raises:
        DataError: naming file, sample and field, for missing fields, wrong
            dimensions, NaN/Inf, empty graphs or matches outside graph 1.
    """
    out: dict[str, np.ndarray] = {}
    for side in "01":
        n = None
        for key in PAIR_KEYS:
            field = f"{key}{side}"
            if field not in s:
                raise DataError("missing", path=path, sample=i, field=field)
            try:
                a = np.asarray(s[field], dtype=np.float32)
            except (TypeError, ValueError, OverflowError) as e:
                raise DataError(
                    f"not numeric ({e})", path=path, sample=i, field=field
                ) from None
            if a.ndim != 2 or (key in ("keypoints", "bbox") and a.shape[1] != 3):
                raise DataError(
                    f"shape {list(a.shape)}, expected [N, "
                    f"{3 if key in ('keypoints', 'bbox') else 'D'}]",
                    path=path,
                    sample=i,
                    field=field,
                )
            if n is None:
                n = a.shape[0]
                if n == 0:
                    raise DataError(
                        "graph has no nodes", path=path, sample=i, field=field
                    )
            elif a.shape[0] != n:
                raise DataError(
                    f"{a.shape[0]} rows, but keypoints{side} has {n}",
                    path=path,
                    sample=i,
                    field=field,
                )
            if not np.isfinite(a).all():
                raise DataError("contains NaN or Inf", path=path, sample=i, field=field)
            out[field] = a
    for key in ("descriptors", "text_embedding"):
        d0, d1 = out[f"{key}0"].shape[1], out[f"{key}1"].shape[1]
        if d0 != d1:
            raise DataError(
                f"dimension {d0} vs {d1} in graph 1",
                path=path,
                sample=i,
                field=f"{key}0",
            )
    if "matches0" not in s:
        raise DataError("missing", path=path, sample=i, field="matches0")
    try:
        m = np.asarray(s["matches0"])
    except (TypeError, ValueError, OverflowError) as e:
        raise DataError(
            f"not an integer array ({e})", path=path, sample=i, field="matches0"
        ) from None
    if m.dtype.kind not in "iu" and not (
        m.dtype.kind == "f" and m.size and np.all(m == np.round(m))
    ):
        if m.size:
            raise DataError(
                f"must be integers, got {m.dtype}",
                path=path,
                sample=i,
                field="matches0",
            )
    m = m.astype(np.int64).reshape(-1)
    n0, n1 = out["keypoints0"].shape[0], out["keypoints1"].shape[0]
    if m.shape[0] != n0:
        raise DataError(
            f"{m.shape[0]} entries for {n0} nodes of graph 0",
            path=path,
            sample=i,
            field="matches0",
        )
    if m.size and (m.min() < -1 or m.max() >= n1):
        raise DataError(
            f"points outside graph 1 (values {m.min()}..{m.max()}, "
            f"graph 1 has {n1} nodes)",
            path=path,
            sample=i,
            field="matches0",
        )
    out["matches0"] = m
    if "overlap_ratio" in s:
        r = s["overlap_ratio"]
        if isinstance(r, bool | np.bool_) or not isinstance(
            r, int | float | np.integer | np.floating
        ):
            raise DataError("not a number", path=path, sample=i, field="overlap_ratio")
        r = float(r)
        if not np.isfinite(r):
            raise DataError("not finite", path=path, sample=i, field="overlap_ratio")
    return out
