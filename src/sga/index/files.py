"""Reading and writing an index folder's arrays and segments, bounded and checked
(SECURITY.md): every array through :func:`sga.data.safe_files.read_npy`.

T_s: scenes of a segment, R_s: their nodes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.durable import (
    atomic_write,
    replace_folder,
)
from sga.data.errors import DataError
from sga.data.io import json_safe, read_json
from sga.data.safe_files import inside, read_npy
from sga.index.format import NODE_DTYPE, Segment


def write_array(path: Path, a: np.ndarray) -> None:
    """`.npy` under a temporary name, renamed when complete (a reader that has
    the old file memory-mapped keeps it)."""
    with atomic_write(path) as f:
        np.save(f, a, allow_pickle=False)


def write_segment(path: Path, seg: Segment) -> None:
    """One segment folder, written under a temporary name and renamed."""
    arrays = {"cls": seg.cls, "ptr": seg.ptr, "desc": seg.desc, "pos": seg.pos}
    if seg.feat is not None:
        arrays["feat"] = seg.feat
    jsons = {"names": seg.names}
    if seg.graphs is not None:  # sga.index.graphs
        more, docs = seg.graphs.arrays()
        arrays.update(more)
        jsons.update(docs)
    write_folder(path, arrays, jsons)


def write_folder(path: Path, arrays: dict[str, Any], jsons: dict[str, Any]) -> None:
    """Folder `path` of `<name>.npy` arrays and `<name>.json` documents, written
    by :func:`~sga.data.durable.replace_folder` (the caller holds the index's
    writer lock)."""
    with replace_folder(path, lock=False) as tmp:
        for name, a in arrays.items():
            np.save(tmp / f"{name}.npy", np.asarray(a), allow_pickle=False)
        for name, doc in jsons.items():
            text = json.dumps(json_safe(doc), allow_nan=False)
            (tmp / f"{name}.json").write_text(text, encoding="utf-8")


def read_array(
    path: Path,
    kind: type,
    shape: tuple[int | None, ...],
    mmap: bool = True,
    root: Path | None = None,
) -> np.ndarray:
    """A checked `.npy` array (:func:`~sga.data.safe_files.read_npy`: a regular
    file inside `root`, its header checked against its size): dtype `kind`,
    `shape` (None = any)."""
    a = read_npy(path, mmap=mmap, root=root)
    ok = a.dtype == np.dtype(kind) and a.ndim == len(shape)
    ok = ok and all(w is None or a.shape[i] == w for i, w in enumerate(shape))
    if not ok:
        want = "[" + ", ".join("*" if w is None else str(w) for w in shape) + "]"
        raise DataError(
            f"expected {np.dtype(kind).name} {want}, got {a.dtype.name} "
            f"{list(a.shape)}",
            path=path,
        )
    return a


def read_segment(path: Path, widths: tuple[int, int, int], root: Path) -> Segment:
    """Open and check one segment folder of the index folder `root` (pointers,
    widths, norms; node rows are checked for finiteness when a candidate is
    read). `widths`: the index's (CLS, descriptor, prior-feature) widths."""
    cls_dim, desc_dim, feat_dim = widths
    inside(path, root)
    cls = read_array(path / "cls.npy", np.float32, (None, cls_dim), root=root)
    t = cls.shape[0]
    ptr = read_array(path / "ptr.npy", np.int64, (t + 1,), mmap=False, root=root)
    r = int(ptr[-1]) if t + 1 else 0
    if ptr[0] != 0 or (np.diff(ptr) < 0).any():
        raise DataError(
            "node offsets must start at 0 and never decrease", path=path / "ptr.npy"
        )
    desc = read_array(path / "desc.npy", NODE_DTYPE, (r, desc_dim), root=root)
    pos = read_array(path / "pos.npy", np.float32, (r, 3), root=root)
    feat = None
    if feat_dim:
        feat = read_array(path / "feat.npy", NODE_DTYPE, (r, feat_dim), root=root)
    names = read_json(path / "names.json", root=root)
    if (
        not isinstance(names, list)
        or len(names) != t
        or not all(isinstance(n, str) for n in names)
    ):
        raise DataError(f"must be a list of {t} strings", path=path / "names.json")
    return Segment(cls, names, ptr, desc, pos, feat, path)
