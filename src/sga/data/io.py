"""File formats: ScanNet-SG topology maps (JSON), released pair pickles, safe loading.

N: nodes, Dv: vision-language dim, Dt: text dim.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.safe_files import JSON_MAX_BYTES, read_bytes
from sga.data.safe_pickle import load_plain_pickle
from sga.data.scene_graph import SceneGraph


def json_safe(x: Any) -> Any:
    """NaN/inf -> None, numpy scalars and arrays -> Python, recursively."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_json(path: str | os.PathLike, doc: Any, indent: int = 1) -> Any:
    """Write `doc` atomically as strict JSON (:func:`json_safe`: no NaN tokens);
    returns the document as written."""
    doc = json_safe(doc)
    with atomic_write(path, "w") as f:
        json.dump(doc, f, indent=indent, allow_nan=False)
    return doc


# ---------------------------------------------------------------------------
# topology_map.json


def _req(d: Any, key: str, path: Path, sample: str | None = None) -> Any:
    d = _obj(d, path, key, sample)
    if key not in d:
        raise DataError("missing", path=path, sample=sample, field=key)
    return d[key]


def _kind(x: Any) -> str:
    """The JSON name of a parsed value's type (for messages)."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}
    names.update({int: "a number", float: "a number", type(None): "null"})
    return names.get(type(x), type(x).__name__)


def _is_number(v: Any) -> bool:
    """A JSON number (int or float, not a boolean)."""
    return type(v) is float or type(v) is int


def _of_type(
    x: Any, kind: type, what: str, path: Path, field: str, sample: str | None
) -> Any:
    """`x` if it is a `kind`, else a DataError saying what was expected."""
    if not isinstance(x, kind):
        raise DataError(
            f"expected {what}, got {_kind(x)}", path=path, sample=sample, field=field
        )
    return x


def _obj(x: Any, path: Path, field: str, sample: str | None = None) -> dict:
    return _of_type(x, dict, "a JSON object", path, field, sample)


def _vec(x: Any, n: int | None, path: Path, sample: str, field: str) -> np.ndarray:
    """A finite float64 vector from a JSON list of numbers (strict: no strings,
    booleans or nulls; numbers within float range)."""
    _of_type(x, list, "a list of numbers", path, field, sample)
    for v in x:
        if not _is_number(v):
            raise DataError(
                f"{_kind(v)} where a number belongs ({str(v)[:40]!r})",
                path=path,
                sample=sample,
                field=field,
            )
    try:
        a = np.array(x, dtype=np.float64)
    except OverflowError:
        raise DataError(
            "a number outside the float range", path=path, sample=sample, field=field
        ) from None
    if n is not None and a.shape[0] != n:
        raise DataError(
            f"{a.shape[0]} numbers, expected {n}",
            path=path,
            sample=sample,
            field=field,
        )
    if not np.isfinite(a).all():
        raise DataError("contains NaN or Inf", path=path, sample=sample, field=field)
    return a


def _str(x: Any, path: Path, sample: str, field: str) -> str:
    if isinstance(x, bool) or not isinstance(x, str | int):
        raise DataError(
            f"expected a string, got {_kind(x)}", path=path, sample=sample, field=field
        )
    return str(x)


def read_json(
    path: str | os.PathLike,
    root: str | os.PathLike | None = None,
    max_bytes: int = JSON_MAX_BYTES,
) -> Any:
    """Parse a JSON file strictly: duplicate keys, NaN/Infinity tokens, bad UTF-8
    and pathological nesting are a :class:`DataError` naming the file.

    The file is read by :func:`~sga.data.safe_files.read_bytes`: a regular file
    of at most `max_bytes`, inside the folder `root` when given (links may not
    leave it)."""
    path = Path(path)

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise DataError(f"duplicate key '{k}'", path=path, field=k)
            out[k] = v
        return out

    def constant(name: str) -> Any:
        raise DataError(f"{name} is not a JSON number", path=path)

    try:
        text = read_bytes(path, max_bytes, root, "JSON file").decode("utf-8")
    except OSError as e:
        raise DataError(f"cannot read ({e})", path=path) from None
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text ({e})", path=path) from None
    try:
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except json.JSONDecodeError as e:
        raise DataError(f"not valid JSON ({e})", path=path) from None
    except RecursionError:
        raise DataError("JSON nested too deeply", path=path) from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        if isinstance(e, DataError):
            raise
        raise DataError(f"not valid JSON ({str(e)[:200]})", path=path) from None


def read_topology_map(path: str | os.PathLike) -> SceneGraph:
    """Read a ScanNet-SG `topology_map.json` into a :class:`SceneGraph`.

    Node order follows the file. Edges of the default hypothesis become
    `edge_index` (row 0 = `source_id`, row 1 = `target_id`) and their attributes
    are kept in `edge_attrs`, so :func:`write_topology_map` reproduces the file.
    Features are kept in float64 so the round trip is exact.

    Raises:
        DataError: naming the file, node/edge and field, for anything that is not
            the format: missing fields, values of the wrong JSON type (a number
            written as a string or boolean, a list where an object belongs),
            numbers outside float range, NaN/Inf, duplicate ids or keys,
            features of different widths, edges to unknown nodes.
    """
    path = Path(path)
    return topology_map_of(read_json(path), path)


def topology_map_of(doc: Any, path: str | os.PathLike) -> SceneGraph:
    """:func:`read_topology_map` of a document already parsed from `path`."""
    path = Path(path)
    doc = _obj(doc, path, "(root)")
    nodes = _obj(_req(_req(doc, "object_nodes", path), "nodes", path), path, "nodes")
    ids, names, pos, vl, text, size, rot = [], [], [], [], [], [], []
    for key, node in nodes.items():
        node = _obj(node, path, "nodes", key)
        nid = _str(_req(node, "id", path, key), path, key, "id")
        if nid != str(key):
            raise DataError(
                f"id '{nid}' differs from its key", path=path, sample=key, field="id"
            )
        ids.append(nid)
        names.append(_str(_req(node, "name", path, key), path, key, "name"))
        pos.append(_vec(_req(node, "position", path, key), 3, path, key, "position"))
        for rows, field in ((vl, "visual_embedding"), (text, "text_embedding")):
            rows.append(_vec(_req(node, field, path, key), None, path, key, field))
        shape = _obj(_req(node, "shape", path, key), path, "shape", key)
        size.append(
            _vec(
                [_req(shape, k, path, key) for k in ("length", "width", "height")],
                3,
                path,
                key,
                "shape",
            )
        )
        o = _obj(_req(shape, "orientation", path, key), path, "shape.orientation", key)
        rot.append(
            _vec([_req(o, k, path, key) for k in "xyzw"], 4, path, key, "orientation")
        )
    for name, rows in (("visual_embedding", vl), ("text_embedding", text)):
        dims = {r.shape[0] for r in rows}
        if len(dims) > 1:
            raise DataError(
                f"nodes have different dimensions {sorted(dims)}", path=path, field=name
            )
    hyps = _obj(doc.get("edge_hypotheses", {}), path, "edge_hypotheses")
    hyp_name = next(iter(hyps), "default_hypothesis") if hyps else None
    hyp = _obj(hyps.get(hyp_name, {}), path, f"edge_hypotheses.{hyp_name}")
    edges = _obj(hyp.get("edges", {}), path, f"edge_hypotheses.{hyp_name}.edges")
    index = {nid: i for i, nid in enumerate(ids)}
    src, dst, attrs = [], [], []
    for ekey, e in edges.items():
        e = _obj(e, path, "edges", ekey)
        s, t = (
            _str(_req(e, "source_id", path, ekey), path, ekey, "source_id"),
            _str(_req(e, "target_id", path, ekey), path, ekey, "target_id"),
        )
        for end, name in ((s, "source_id"), (t, "target_id")):
            if end not in index:
                raise DataError(
                    f"unknown node id '{end}'", path=path, sample=ekey, field=name
                )
        src.append(index[s])
        dst.append(index[t])
        attrs.append({"_key": ekey, **e})
    n = len(ids)

    def stack(rows: list[np.ndarray], d: int) -> np.ndarray:
        return np.stack(rows) if rows else np.zeros((0, d))

    meta = {
        "source": str(path),
        "free_space_nodes": doc.get("free_space_nodes", {"nodes": {}}),
        "hypothesis": {k: v for k, v in hyp.items() if k != "edges"},
        "hypothesis_name": hyp_name,
    }
    return SceneGraph(
        ids=ids,
        names=names,
        pos=stack(pos, 3),
        vl=stack(vl, 0) if n else None,
        text=stack(text, 0) if n else None,
        size=stack(size, 3),
        rot=stack(rot, 4),
        edge_index=torch.tensor([src, dst], dtype=torch.long).reshape(2, -1),
        edge_attrs=attrs,
        meta=meta,
    )


def write_topology_map(graph: SceneGraph, path: str | os.PathLike) -> None:
    """Write a :class:`SceneGraph` as a ScanNet-SG `topology_map.json` (atomically).

    Edges: the graph's `edge_attrs` when present (as read), otherwise one edge per
    undirected pair of `edge_index` with distance, unit direction and "next to".
    Missing features are written as empty lists.
    """
    n = graph.num_nodes
    pos = graph.pos.double().tolist()
    vl = graph.vl.double().tolist() if graph.vl is not None else [[]] * n
    text = graph.text.double().tolist() if graph.text is not None else [[]] * n
    size = graph.size.double().tolist()
    rot = graph.rot.double().tolist()
    nodes = {}
    for i, nid in enumerate(graph.ids):
        nodes[nid] = {
            "id": nid,
            "position": pos[i],
            "name": graph.names[i],
            "visual_embedding": vl[i],
            "text_embedding": text[i],
            "shape": {
                "length": size[i][0],
                "width": size[i][1],
                "height": size[i][2],
                "orientation": dict(zip("xyzw", rot[i])),
            },
        }
    edges: dict[str, dict] = {}
    if graph.edge_attrs is not None:
        for a in graph.edge_attrs:
            a = dict(a)
            key = a.pop("_key", f"{a['source_id']}-{a['target_id']}")
            edges[key] = a
    elif graph.edge_index is not None:
        seen = set()
        p = graph.pos.double()
        for s, t in graph.edge_index.t().tolist():
            pair = (min(s, t), max(s, t))
            if s == t or pair in seen:
                continue
            seen.add(pair)
            a, b = pair
            d = p[b] - p[a]
            dist = float(d.norm())
            direction = (d / dist).tolist() if dist > 0 else [0.0, 0.0, 0.0]
            sid, tid = graph.ids[a], graph.ids[b]
            edges[f"{sid}-{tid}"] = {
                "source_id": sid,
                "target_id": tid,
                "distance": dist,
                "direction": direction,
                "description": "next to",
            }
    hyp_name = graph.meta.get("hypothesis_name") or "default_hypothesis"
    hyp_meta = graph.meta.get("hypothesis") or {"id": hyp_name, "confidence": 1.0}
    doc = {
        "object_nodes": {"nodes": nodes},
        "free_space_nodes": graph.meta.get("free_space_nodes", {"nodes": {}}),
        "edge_hypotheses": {hyp_name: {"edges": edges, **hyp_meta}},
    }
    with atomic_write(path, "w") as f:
        f.write(json.dumps(doc, indent=4))


# ---------------------------------------------------------------------------
# released pickles (read by the exact unpickler of sga.data.safe_pickle)

# `data_list_<kind>_matching_<A>_<B>.pkl`, kind self / cross / subscan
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


# ---------------------------------------------------------------------------
# validation of one released sample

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
