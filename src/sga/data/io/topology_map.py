"""ScanNet-SG topology maps (``topology_map.json``): the scene-graph file of the
dataset and of sga, read and written. N: nodes, Dv: vision-language dim, Dt: text
dim.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.io.json_files import (
    _obj,
    _req,
    _str,
    _vec,
    read_json,
)
from sga.data.scene_graph import SceneGraph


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
    """Write a :class:`SceneGraph` as a ScanNet-SG `topology_map.json` (atomically;
    the document of :func:`topology_map_doc`)."""
    with atomic_write(path, "w") as f:
        f.write(json.dumps(topology_map_doc(graph), indent=4))


def topology_map_doc(graph: SceneGraph) -> dict[str, Any]:
    """The topology-map document of a :class:`SceneGraph` (plain JSON data).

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
    return {
        "object_nodes": {"nodes": nodes},
        "free_space_nodes": graph.meta.get("free_space_nodes", {"nodes": {}}),
        "edge_hypotheses": {hyp_name: {"edges": edges, **hyp_meta}},
    }
