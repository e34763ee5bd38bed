"""Spark-DSG (Hydra's dynamic scene graphs): chosen layers to a SceneGraph and back,
and the gate a file passes before spark-dsg's own parser sees it. N: nodes.

Two readers give the same graph: :func:`from_spark_dsg` reads a loaded
``DynamicSceneGraph``, :func:`dsg_json_graph` the JSON document itself (both the
2023 encoding and spark-dsg 1.1's). The JSON reader needs no spark-dsg, and it
reads what spark-dsg refuses: a file with an edge to a node that it does not hold
(Hydra writes such files) is read, its dangling edges skipped and counted.

What a node becomes (:func:`_graph_of`):

- **which nodes**: those of the chosen `layers` (default: the objects layer;
  ``places`` and ``rooms`` add context nodes); agents share the objects layer id
  in older files and are never read;
- **names**: the semantic label named by the user's label space, else by the
  file's own (metadata), else the node's ``name`` when it is not its symbol
  (``O(11)`` is a symbol, not a label), else ``label 11`` with a warning
  (:mod:`sga.data.io.labelspace`);
- **centre and box**: the bounding box's centre and dimensions (AABB ``min`` /
  ``max``, or ``dimensions``) and its orientation ``world_R_center``; a node with
  no valid box keeps its ``position`` and a point-like box;
- **orientation**: the box's; an axis-aligned box has none, so its
  ``world_R_object`` is kept in ``meta["object_rot"]``;
- **features**: ``semantic_feature`` as vl when every node has one of one width;
- **edges**: the file's edges between read nodes, both directions. sga's models
  rebuild their own kNN edges (:func:`sga.data.graph.graph_data`), so these are
  kept for the round trip; ``meta["edges"]`` says so.

Every label id goes to ``meta["semantic_labels"]``, every node's layer to
``meta["node_layers"]``.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError, DataWarning
from sga.data.io.labelspace import (
    DEFAULT_LAYERS,
    LAYERS,
    OBJECTS_LAYER,
    LabelSpace,
    labelspace_of_metadata,
    layer_ids,
)
from sga.data.io.spark_files import check_spark_file
from sga.data.scene_graph import UPRIGHT, SceneGraph, matrix_to_quat

MAX_DSG_NODES = 1 << 22  # nodes a Spark-DSG document may hold
_AGENT = "AgentNodeAttributes"
_SYMBOL = re.compile(r"^[A-Za-z]\(\d+\)$")  # a node symbol such as O(11)
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _spark_dsg() -> Any:
    try:
        import spark_dsg
    except ImportError as e:
        raise ImportError(
            "Spark-DSG support needs the optional package spark_dsg "
            "(pip install spark-dsg, see github.com/MIT-SPARK/Spark-DSG); "
            f"importing it failed: {e}"
        ) from None
    return spark_dsg


def symbol_of(key: int) -> str:
    """The node symbol of a 64-bit Spark-DSG node id: ``O(11)``."""
    c = (key >> 56) & 0xFF
    index = key & ((1 << 56) - 1)
    return f"{chr(c)}({index})" if 32 < c < 127 else str(key)


# ---------------------------------------------------------------------------
# one node, as both readers see it


@dataclass
class _Node:
    """A Spark-DSG node, format-neutral."""

    key: int
    layer: int
    name: str
    label: int | None
    position: np.ndarray  # [3]
    center: np.ndarray | None = None  # [3] box centre (None: no valid box)
    size: np.ndarray | None = None  # [3] box dimensions
    rot: tuple[float, ...] = _IDENTITY  # box orientation, xyzw
    object_rot: tuple[float, ...] = _IDENTITY  # world_R_object, xyzw
    feature: np.ndarray | None = None  # semantic_feature [D]
    metadata: dict = field(default_factory=dict)


def _finite(x: Any, n: int | None) -> np.ndarray | None:
    """`x` as a float64 vector of `n` finite numbers, or None."""
    try:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if (n is not None and a.shape[0] != n) or not np.isfinite(a).all():
        return None
    return a


def _quat(q: Any) -> tuple[float, ...] | None:
    """A JSON quaternion {w, x, y, z} as a unit xyzw tuple, or None."""
    if not isinstance(q, dict):
        return None
    v = _finite([q.get(k) for k in "xyzw"], 4)
    if v is None or not 0.5 < np.linalg.norm(v) < 2.0:
        return None
    return tuple((v / np.linalg.norm(v)).tolist())


def _json_box(
    b: Any,
) -> tuple[np.ndarray | None, np.ndarray | None, tuple[float, ...]] | None:
    """(centre, size, xyzw) of a JSON bounding box; None when malformed; (None,
    None, identity) when the file says the box is invalid."""
    if b is None or (isinstance(b, dict) and b.get("type") == "INVALID"):
        return None, None, _IDENTITY
    if not isinstance(b, dict):
        return None
    rot = _quat(b.get("world_R_center", {"w": 1, "x": 0, "y": 0, "z": 0}))
    if "dimensions" in b:
        size = _finite(b["dimensions"], 3)
        center = _finite(b.get("world_P_center"), 3)
    else:
        lo, hi = _finite(b.get("min"), 3), _finite(b.get("max"), 3)
        if lo is None or hi is None:
            return None
        size = hi - lo
        center = _finite(b.get("world_P_center", (lo + hi) / 2), 3)
    if rot is None or size is None or center is None or (size < 0).any():
        return None
    return center, size, rot


def _json_feature(f: Any) -> np.ndarray | None:
    """A JSON Eigen matrix {rows, cols, data} with one column (or row), or None."""
    if not isinstance(f, dict) or not f.get("data"):
        return None
    rows, cols = f.get("rows"), f.get("cols")
    if not (isinstance(rows, int) and isinstance(cols, int)) or min(rows, cols) != 1:
        return None
    return _finite(f["data"], rows * cols)


def _json_node(n: Any, wanted: tuple[int, ...]) -> _Node | str | None:
    """A JSON node as a :class:`_Node`; None when not of the chosen layers; a
    reason (str) when it is, but malformed."""
    if not isinstance(n, dict):
        return "not an object"
    layer, a, key = n.get("layer"), n.get("attributes"), n.get("id")
    if layer not in wanted or n.get("partition", 0) not in (0, None):
        return None
    if not isinstance(a, dict) or a.get("type") == _AGENT:
        return None if isinstance(a, dict) else "no attributes"
    if isinstance(key, bool) or not isinstance(key, int) or not 0 <= key < 1 << 64:
        return "id"
    pos = _finite(a.get("position"), 3)
    if pos is None:
        return "position"
    box = _json_box(a.get("bounding_box"))
    if box is None:
        return "bounding_box"
    label = a.get("semantic_label")
    if label is not None and (isinstance(label, bool) or not isinstance(label, int)):
        return "semantic_label"
    name = a.get("name", "")
    meta = a.get("metadata", {})
    return _Node(
        key=key,
        layer=layer,
        name=name if isinstance(name, str) else "",
        label=label,
        position=pos,
        center=box[0],
        size=box[1],
        rot=box[2],
        object_rot=_quat(a.get("world_R_object")) or _IDENTITY,
        feature=_json_feature(a.get("semantic_feature")),
        metadata=meta if isinstance(meta, dict) else {},
    )


def _spark_node(node: Any, layer: int) -> _Node:
    """A spark-dsg node (of a chosen layer) as a :class:`_Node`."""
    a = node.attributes
    md = {}
    if hasattr(a, "metadata") and hasattr(a.metadata, "get"):
        md = a.metadata.get() or {}
    center = size = None
    rot = _IDENTITY
    box = getattr(a, "bounding_box", None)
    if box is not None and box.is_valid():
        center = np.asarray(box.world_P_center, np.float64).reshape(3)
        size = np.asarray(box.dimensions, np.float64).reshape(3)
        R = np.asarray(box.world_R_center, np.float64).reshape(3, 3)
        rot = tuple(matrix_to_quat(R).tolist())
    q = getattr(a, "world_R_object", None)
    object_rot = (
        _IDENTITY
        if q is None
        else _quat({k: float(getattr(q, k)) for k in "wxyz"}) or _IDENTITY
    )
    feat = np.asarray(getattr(a, "semantic_feature", np.zeros((0, 1))))
    return _Node(
        key=node.id.value,
        layer=layer,
        name=str(getattr(a, "name", "") or ""),
        label=getattr(a, "semantic_label", None),
        position=np.asarray(a.position, np.float64).reshape(3),
        center=center,
        size=size,
        rot=rot,
        object_rot=object_rot,
        feature=feat.reshape(-1).astype(np.float64) if min(feat.shape) == 1 else None,
        metadata=md,
    )


# ---------------------------------------------------------------------------
# nodes to a SceneGraph


def _name(n: _Node, spaces: Sequence[LabelSpace | None]) -> str | None:
    """The node's label text, or None when nothing names it."""
    for s in spaces:
        if s is not None and n.label is not None and s.name(n.label) is not None:
            return s.name(n.label)
    if n.name.strip() and not _SYMBOL.match(n.name.strip()):
        return n.name.strip()
    return None


def _graph_of(
    nodes: list[_Node],
    edges: list[tuple[int, int]],
    known: set[int],
    path: str,
    labelspace: LabelSpace | None,
    file_spaces: dict[int, LabelSpace | None],
    skipped: dict[str, int],
) -> SceneGraph:
    """The SceneGraph of format-neutral nodes (module docstring); one warning
    counts what was skipped, one names the nodes left without a label name."""
    nodes = sorted(nodes, key=lambda n: (n.layer, n.key))
    index = {n.key: k for k, n in enumerate(nodes)}
    ids, names, unnamed = [], [], 0
    context = {v: k[:-1] for k, v in LAYERS.items() if v != OBJECTS_LAYER}
    for n in nodes:
        ids.append(str(n.metadata.get("sga_id", symbol_of(n.key))))
        user = labelspace if n.layer == OBJECTS_LAYER else None
        name = _name(n, (user, file_spaces.get(n.layer)))
        if name is None and n.layer != OBJECTS_LAYER:
            name = context[n.layer]
        if name is None:
            unnamed += 1
            name = f"label {n.label}" if n.label is not None else "object"
        names.append(name)
    if unnamed:
        warnings.warn(
            f"{path}: {unnamed} of {len(nodes)} nodes have a semantic label that "
            "no label space names: they are called 'label <id>' (give the "
            "mapper's label space, e.g. sga.align --labelspace FILE)",
            DataWarning,
            stacklevel=3,
        )
    src, dst, dangling = [], [], 0
    for s, t in edges:
        if s in index and t in index:
            if s != t:
                src += [index[s], index[t]]
                dst += [index[t], index[s]]
        elif s not in known or t not in known:
            dangling += 1
    if dangling:
        skipped["edges to nodes the file does not hold"] = dangling
    if skipped:
        what = ", ".join(f"{v} {k}" for k, v in skipped.items())
        warnings.warn(
            f"{path}: skipped {what}; read {len(nodes)} nodes",
            DataWarning,
            stacklevel=3,
        )
    n = len(nodes)
    feats = [x.feature for x in nodes]
    widths = {0 if f is None else len(f) for f in feats}
    vl = np.stack(feats) if n and len(widths) == 1 and 0 not in widths else None
    object_rot = [list(x.object_rot) for x in nodes]
    meta: dict[str, Any] = {
        "source_format": "spark_dsg",
        UPRIGHT: True,  # a mapper's world frame: z is the gravity axis
        "semantic_labels": [x.label for x in nodes],
        "node_layers": [x.layer for x in nodes],
        "edges": f"{len(src) // 2} edges of the file kept (both ways); sga's "
        "models build their own kNN edges",
    }
    if any(r != list(_IDENTITY) for r in object_rot):
        meta["object_rot"] = object_rot
    used = labelspace or file_spaces.get(OBJECTS_LAYER)
    if used is not None:
        meta["labelspace"] = used.source
    text = [x.metadata.get("text") for x in nodes]
    return SceneGraph(
        ids=ids,
        names=names,
        pos=np.stack([x.position if x.center is None else x.center for x in nodes])
        if n
        else np.zeros((0, 3)),
        vl=vl,
        text=np.asarray(text, np.float64) if n and all(text) else None,
        size=np.stack([np.zeros(3) if x.size is None else x.size for x in nodes])
        if n
        else None,
        rot=np.asarray([x.metadata.get("rot", x.rot) for x in nodes], np.float64)
        if n
        else None,
        edge_index=torch.tensor([src, dst], dtype=torch.long).reshape(2, -1),
        meta=meta,
    )


def dsg_json_graph(
    doc: Any,
    path: str | os.PathLike,
    labelspace: LabelSpace | None = None,
    layers: Sequence[str] = DEFAULT_LAYERS,
) -> SceneGraph:
    """A Spark-DSG JSON document (already parsed, :func:`~sga.data.io.read_json`)
    as a SceneGraph of the chosen `layers`, without spark-dsg.

    A node of a chosen layer that is malformed (a position that is not three
    finite numbers, a broken box) and an edge to a node that the file does not
    hold are skipped; one :class:`~sga.data.errors.DataWarning` counts them.

    Raises:
        DataError: not a Spark-DSG document (``nodes`` and ``edges`` lists), or
            more than :data:`MAX_DSG_NODES` nodes.
    """
    check_spark_file(path, doc)
    wanted = layer_ids(layers)
    if len(doc["nodes"]) > MAX_DSG_NODES:
        raise DataError(f"more than {MAX_DSG_NODES} nodes", path=path, field="nodes")
    nodes: list[_Node] = []
    keys: set[int] = set()
    bad: dict[str, int] = {}
    for raw in doc["nodes"]:
        if isinstance(raw, dict) and isinstance(raw.get("id"), int):
            keys.add(raw["id"])
        got = _json_node(raw, wanted)
        if isinstance(got, _Node):
            nodes.append(got)
        elif isinstance(got, str):
            bad[got] = bad.get(got, 0) + 1
    skipped: dict[str, int] = {}
    if bad:
        why = ", ".join(f"{v} with a bad '{k}'" for k, v in sorted(bad.items()))
        skipped[f"malformed nodes ({why})"] = sum(bad.values())
    edges = []
    broken = 0
    for e in doc["edges"]:
        s, t = (e.get("source"), e.get("target")) if isinstance(e, dict) else (0, 0)
        if not (isinstance(s, int) and isinstance(t, int)):
            broken += 1
            continue
        edges.append((s, t))
    if broken:
        skipped["malformed edges"] = broken
    spaces = {
        layer: labelspace_of_metadata(doc.get("metadata"), path, layer)
        for layer in wanted
    }
    return _graph_of(nodes, edges, keys, str(path), labelspace, spaces, skipped)


def from_spark_dsg(
    G: Any,
    labelspace: LabelSpace | None = None,
    layers: Sequence[str] = DEFAULT_LAYERS,
    path: str = "Spark-DSG graph",
) -> SceneGraph:
    """The chosen `layers` of a Spark-DSG `DynamicSceneGraph` as a SceneGraph
    (module docstring); node ids, text features and box orientations from
    metadata written by :func:`to_spark_dsg` when present."""
    dsg = _spark_dsg()
    wanted = layer_ids(layers)
    nodes = []
    for layer in wanted:
        if layer == OBJECTS_LAYER:
            got = G.get_layer(dsg.DsgLayers.OBJECTS).nodes
        elif G.has_layer(layer):
            got = G.get_layer(layer).nodes
        else:
            got = []
        nodes += [_spark_node(n, layer) for n in got]
    edges = [(e.source, e.target) for e in G.edges]
    keys = {n.id.value for n in G.nodes}
    md = G.metadata.get() if hasattr(G, "metadata") else {}
    spaces = {layer: labelspace_of_metadata(md, path, layer) for layer in wanted}
    return _graph_of(nodes, edges, keys, path, labelspace, spaces, {})


# ---------------------------------------------------------------------------
# writing


def to_spark_dsg(
    graph: SceneGraph,
    labelspace: LabelSpace | None = None,
    node_metadata: Sequence[dict] | None = None,
    metadata: dict | None = None,
) -> Any:
    """The graph as the objects layer of a Spark-DSG `DynamicSceneGraph`.

    Node i becomes object `NodeSymbol("O", i)` with `name`, `position`, a
    bounding box of the node's size at its centre, `semantic_feature` = vl (a
    column) and `semantic_label` from ``meta["semantic_labels"]``; the node id,
    text features and box orientation go to the node's metadata, with
    `node_metadata[i]` (e.g. its match). `labelspace` (else one built from the
    graph's own labels and names) is stored as the objects layer's label space,
    `metadata` as the graph's. Edges become (undirected) object-layer edges.
    Tested against spark-dsg 1.1.3 where it installs.
    """
    dsg = _spark_dsg()
    G = dsg.DynamicSceneGraph()
    pos = graph.pos.double().numpy()
    size = graph.size.double().numpy()
    labels = graph.meta.get("semantic_labels") or [None] * graph.num_nodes
    named: dict[int, str] = {}
    for i, (nid, name) in enumerate(zip(graph.ids, graph.names)):
        a = dsg.ObjectNodeAttributes()
        a.name = name
        a.position = pos[i]
        a.bounding_box = dsg.BoundingBox(
            size[i].astype(np.float32), pos[i].astype(np.float32)
        )
        if labels[i] is not None:
            a.semantic_label = int(labels[i])
            named.setdefault(int(labels[i]), name)
        if graph.vl is not None:
            a.semantic_feature = graph.vl[i].double().numpy().reshape(-1, 1)
        md = {"sga_id": nid, "rot": graph.rot[i].double().tolist()}
        if graph.text is not None:
            md["text"] = graph.text[i].double().tolist()
        if node_metadata is not None:
            md.update(node_metadata[i])
        if hasattr(a, "metadata") and hasattr(a.metadata, "set"):
            a.metadata.set(md)
        G.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol("O", i).value, a)
    if graph.edge_index is not None:
        for j, i in graph.edge_index.t().tolist():
            if i != j:
                G.insert_edge(
                    dsg.NodeSymbol("O", j).value, dsg.NodeSymbol("O", i).value
                )
    names = labelspace.names if labelspace is not None else named
    if names:
        G.set_labelspace(dsg.Labelspace(dict(names)), OBJECTS_LAYER, 0)
    if metadata:
        G.metadata.add(metadata)
    return G
