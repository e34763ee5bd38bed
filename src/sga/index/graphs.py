"""The stored scenes' graphs: what a scene index keeps beside the encoded nodes
so that a match against a stored scene can be verified and reported, which makes
the index a relocalisation map (:class:`sga.Relocalizer`).

T_s: scenes of a segment, R_s: their nodes, Dt / Dv: text / visual widths.

Per node: its id and label, its box size (the verification's tolerances), its
text and visual features (the zero-shot similarity that re-associates nodes),
both in float16; per scene, whether its z axis is gravity (``upright``). The
positions are the segment's ``pos.npy``. Not kept: edges and box orientations
(no verification step reads them).

Files of a segment folder::

    size.npy    [R_s, 3] float32
    text.npy    [R_s, Dt] float16 (only with Dt > 0)
    vl.npy      [R_s, Dv] float16 (only with Dv > 0)
    nodes.json  {"ids": [R_s], "labels": [R_s], "upright": [T_s]}
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.io import read_json
from sga.data.scene_graph import UPRIGHT, SceneGraph
from sga.index.files import read_array
from sga.index.format import NODE_DTYPE, POS_MAX, WIDTH_MAX, StoredGraphs


def graph_widths(graph: SceneGraph) -> tuple[int, int]:
    """(Dt, Dv) of a graph (0: it has no such features)."""
    return tuple(0 if x is None else int(x.shape[1]) for x in (graph.text, graph.vl))


def pack_graphs(graphs: Sequence[SceneGraph], widths: tuple[int, int]) -> StoredGraphs:
    """The graphs of T_s scenes, in order, as one segment stores them.

    Raises:
        ValueError: a graph whose text / visual widths are not `widths`.
    """
    for k, g in enumerate(graphs):
        if graph_widths(g) != tuple(widths):
            raise ValueError(
                f"scene {k}: text / visual widths {graph_widths(g)}, the index "
                f"stores {tuple(widths)}"
            )

    def cat(name: str, width: int, dtype: type) -> np.ndarray:
        parts = [getattr(g, name).float().numpy().reshape(-1, width) for g in graphs]
        return np.concatenate([np.zeros((0, width)), *parts]).astype(dtype)

    return StoredGraphs(
        ids=[i for g in graphs for i in g.ids],
        labels=[n for g in graphs for n in g.names],
        upright=[bool(g.meta.get(UPRIGHT)) for g in graphs],
        size=cat("size", 3, np.float32),
        text=cat("text", widths[0], NODE_DTYPE) if widths[0] else None,
        vl=cat("vl", widths[1], NODE_DTYPE) if widths[1] else None,
    )


def _strings(doc: dict, key: str, n: int, path: Path) -> list:
    v = doc.get(key)
    kind = bool if key == "upright" else str
    if not isinstance(v, list) or len(v) != n or not all(type(x) is kind for x in v):
        raise DataError(f"must be a list of {n} {kind.__name__}s", path=path, field=key)
    return v


def read_graphs(
    path: Path,
    ptr: np.ndarray,
    widths: tuple[int, int],
    root: Path,
) -> StoredGraphs:
    """Open and check the graph files of the segment folder `path` (`ptr`: its
    node offsets `[T_s + 1]`; rows are checked for finiteness when a scene is
    read)."""
    t, r = len(ptr) - 1, int(ptr[-1])
    doc_path = path / "nodes.json"
    doc = read_json(doc_path, root=root)
    if not isinstance(doc, dict):
        raise DataError("expected an object", path=doc_path)
    ids = _strings(doc, "ids", r, doc_path)
    labels = _strings(doc, "labels", r, doc_path)
    upright = _strings(doc, "upright", t, doc_path)
    for j in range(t):
        a, b = int(ptr[j]), int(ptr[j + 1])
        if len(set(ids[a:b])) != b - a:
            raise DataError(
                f"scene {j} has repeated node ids", path=doc_path, field="ids"
            )
    size = read_array(path / "size.npy", np.float32, (r, 3), root=root)
    feats = [
        read_array(path / f"{name}.npy", NODE_DTYPE, (r, w), root=root) if w else None
        for name, w in zip(("text", "vl"), widths, strict=True)
    ]
    return StoredGraphs(ids, labels, upright, size, *feats)


def scene_graph(
    g: StoredGraphs,
    j: int,
    a: int,
    b: int,
    pos: np.ndarray,
    name: str,
    folder: Path | None,
) -> SceneGraph:
    """Scene `j` (its nodes `a:b` of the segment; `pos` `[b - a, 3]`) as a
    :class:`SceneGraph` named `name` (``meta["source"]``).

    Raises:
        DataError: non-finite or out-of-range rows, naming the file.
    """
    rows = {"pos": pos, "size": g.size[a:b], "text": None, "vl": None}
    for key in ("text", "vl"):
        if (x := getattr(g, key)) is not None:
            rows[key] = x[a:b]
    for key, x in rows.items():
        if x is not None and not np.isfinite(x).all():
            raise DataError(
                f"scene {name!r} (row {j}) has non-finite values",
                path=None if folder is None else folder / f"{key}.npy",
            )
    for key, least in (("pos", -POS_MAX), ("size", 0.0)):
        x = rows[key]
        if x.size and (x.min() < least or x.max() > POS_MAX):
            raise DataError(
                f"scene {name!r} (row {j}) has {key} outside "
                f"[{least:g}, {POS_MAX:g}] m",
                path=None if folder is None else folder / f"{key}.npy",
            )

    def tensor(x: np.ndarray | None) -> torch.Tensor | None:
        """A float32 copy (the rows are memory-mapped, read-only)."""
        return None if x is None else torch.tensor(np.asarray(x), dtype=torch.float32)

    return SceneGraph(
        ids=g.ids[a:b],
        names=g.labels[a:b],
        pos=tensor(rows["pos"]),
        vl=tensor(rows["vl"]),
        text=tensor(rows["text"]),
        size=tensor(rows["size"]),
        meta={"source": name, UPRIGHT: g.upright[j]},
    )


def stored_widths(doc: Any, meta_path: Path) -> tuple[int, int] | None:
    """``index.json``'s ``graphs``: null (no graphs; absent in older files) or
    ``{"text_dim", "vl_dim"}``, each in 0..:data:`WIDTH_MAX`."""
    if doc is None:
        return None
    keys = ("text_dim", "vl_dim")
    if not isinstance(doc, dict) or sorted(doc) != sorted(keys):
        raise DataError(
            "must be null or {text_dim, vl_dim}", path=meta_path, field="graphs"
        )
    for key in keys:
        v = doc[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= WIDTH_MAX:
            raise DataError(
                f"must be a width in 0..{WIDTH_MAX}", path=meta_path, field=key
            )
    return doc["text_dim"], doc["vl_dim"]
