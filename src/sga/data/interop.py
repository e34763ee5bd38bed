"""SceneGraph <-> networkx, Spark-DSG (Hydra) and PyTorch Geometric.

N: nodes, E: edges, Dv: vision-language dim, Dt: text dim, M/N: nodes of graph 0/1.

- :func:`to_networkx` / :func:`from_networkx`: a `networkx.DiGraph` with one node
  per scene-graph node (key = node id) carrying `name`, `pos`, `size`, `rot`, `vl`,
  `text` as float numpy arrays, and one edge j -> i per column of `edge_index`;
  the round trip is exact (values, dtypes, node and edge order, metadata).
- :func:`to_spark_dsg` / :func:`from_spark_dsg` / :func:`read_scene_graph`: the
  objects layer of a Spark-DSG `DynamicSceneGraph` (the optional extra
  ``pip install spark-dsg``; a clear ImportError otherwise).
- :func:`to_pyg`: one graph as a `torch_geometric.data.Data`;
  :func:`to_graph_pair` / :func:`graphs_from_pair` / :func:`split_pair`: a
  :class:`~sga.data.pair.GraphPair` from two graphs and back, or as two plain
  `Data` graphs + matches for PyG users.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.graph import graph_data
from sga.data.io import (
    read_json,
    topology_map_of,
    write_topology_map,
)
from sga.data.pair import GraphPair
from sga.data.safe_files import DSG_MAX_BYTES, open_regular
from sga.data.scene_graph import (
    KNN_K,
    KNN_MAX_DIST,
    MODALITIES,
    SceneGraph,
    knn_edges,
)

FEATURES = ("pos", "size", "rot", "vl", "text")

# ---------------------------------------------------------------------------
# networkx


def to_networkx(graph: SceneGraph) -> Any:
    """The graph as a `networkx.DiGraph` (see the module docstring).

    Node attributes: `name` (str), `index` (int, position in the graph), `pos`,
    `size`, `rot`, `vl`, `text` (numpy rows; `vl`/`text` absent when the graph has
    none). Edge attributes: `index` (column of `edge_index`) and, when the graph
    has them, the JSON edge attributes. Graph attributes: `meta` (a deep copy),
    `features` (which of vl/text exist), `has_edges`, `has_edge_attrs`.

    Raises:
        DataError: `edge_index` holds the same directed edge twice (a DiGraph
            cannot represent that).
    """
    import networkx as nx

    g = nx.DiGraph()
    present = [k for k in ("vl", "text") if getattr(graph, k) is not None]
    g.graph.update(
        meta=copy.deepcopy(graph.meta),
        features=present,
        has_edges=graph.edge_index is not None,
        has_edge_attrs=graph.edge_attrs is not None,
    )
    arrays = {
        k: getattr(graph, k).numpy() for k in FEATURES if getattr(graph, k) is not None
    }
    for i, (nid, name) in enumerate(zip(graph.ids, graph.names)):
        g.add_node(
            nid, name=name, index=i, **{k: a[i].copy() for k, a in arrays.items()}
        )
    if graph.edge_index is not None:
        for e, (j, i) in enumerate(graph.edge_index.t().tolist()):
            u, v = graph.ids[j], graph.ids[i]
            if g.has_edge(u, v):
                raise DataError(f"edge {u} -> {v} appears twice", field="edge_index")
            attrs = (
                {} if graph.edge_attrs is None else copy.deepcopy(graph.edge_attrs[e])
            )
            g.add_edge(u, v, index=e, **attrs)
    return g


def _stack(rows: list[np.ndarray], name: str, n: int) -> np.ndarray | None:
    if not rows:
        return None
    if len(rows) != n:
        raise DataError(f"{len(rows)} of {n} nodes carry '{name}'", field=name)
    return np.stack([np.asarray(r) for r in rows])


def from_networkx(g: Any) -> SceneGraph:
    """A SceneGraph from a networkx graph (the inverse of :func:`to_networkx`).

    Any (Di)Graph works whose nodes carry `pos` (3 numbers); `name`, `size`,
    `rot`, `vl`, `text` are optional (all nodes or none). Node order follows the
    `index` attribute when every node has one, else iteration order; edges the
    same. An undirected graph gives both directions of each edge.
    """
    nodes = list(g.nodes(data=True))
    if nodes and all("index" in d for _, d in nodes):
        nodes.sort(key=lambda nd: nd[1]["index"])
    n = len(nodes)
    ids = [str(k) for k, _ in nodes]
    for k, d in nodes:
        if "pos" not in d:
            raise DataError("node has no 'pos'", sample=str(k), field="pos")
    cols = {
        key: _stack([d[key] for _, d in nodes if key in d], key, n) for key in FEATURES
    }
    if n == 0:
        cols["pos"] = np.zeros((0, 3))
    index = {k: i for i, (k, _) in enumerate(nodes)}
    edges = list(g.edges(data=True))
    if edges and all("index" in d for _, _, d in edges):
        edges.sort(key=lambda e: e[2]["index"])
    src, dst, attrs = [], [], []
    directed = g.is_directed()
    for u, v, d in edges:
        pairs = [(u, v)] if directed else [(u, v), (v, u)]
        for a, b in pairs:
            src.append(index[a])
            dst.append(index[b])
            attrs.append({k: copy.deepcopy(x) for k, x in d.items() if k != "index"})
    has_edges = g.graph.get("has_edges", bool(edges))
    keep_attrs = g.graph.get("has_edge_attrs", False)
    return SceneGraph(
        ids=ids,
        names=[str(d.get("name", "")) for _, d in nodes],
        pos=cols["pos"],
        vl=cols["vl"],
        text=cols["text"],
        size=cols["size"],
        rot=cols["rot"],
        edge_index=torch.tensor([src, dst], dtype=torch.long).reshape(2, -1)
        if has_edges
        else None,
        edge_attrs=attrs if keep_attrs else None,
        meta=copy.deepcopy(g.graph.get("meta", {})),
    )


# ---------------------------------------------------------------------------
# Spark-DSG (optional extra)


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


def to_spark_dsg(graph: SceneGraph) -> Any:
    """The graph as the objects layer of a Spark-DSG `DynamicSceneGraph`.

    Node i becomes object `NodeSymbol("O", i)` with `name`, `position`, a
    bounding box of the node's size at its centre, `semantic_feature` = vl (a
    column); the node id, text features and box orientation go to the node's
    metadata where the installed Spark-DSG has it. Edges become (undirected)
    object-layer edges. Tested against spark-dsg 1.1.3 where it installs.
    """
    dsg = _spark_dsg()
    G = dsg.DynamicSceneGraph()
    pos = graph.pos.double().numpy()
    size = graph.size.double().numpy()
    for i, (nid, name) in enumerate(zip(graph.ids, graph.names)):
        a = dsg.ObjectNodeAttributes()
        a.name = name
        a.position = pos[i]
        a.bounding_box = dsg.BoundingBox(
            size[i].astype(np.float32), pos[i].astype(np.float32)
        )
        if graph.vl is not None:
            a.semantic_feature = graph.vl[i].double().numpy().reshape(-1, 1)
        md = {"sga_id": nid, "rot": graph.rot[i].double().tolist()}
        if graph.text is not None:
            md["text"] = graph.text[i].double().tolist()
        if hasattr(a, "metadata") and hasattr(a.metadata, "set"):
            a.metadata.set(md)
        G.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol("O", i).value, a)
    if graph.edge_index is not None:
        for j, i in graph.edge_index.t().tolist():
            if i != j:
                G.insert_edge(
                    dsg.NodeSymbol("O", j).value, dsg.NodeSymbol("O", i).value
                )
    return G


def from_spark_dsg(G: Any) -> SceneGraph:
    """The objects layer of a Spark-DSG `DynamicSceneGraph` as a SceneGraph.

    Positions, names (falling back to the semantic label), box sizes, vl from
    `semantic_feature` when every node has one; node ids, text features and box
    orientations from metadata written by :func:`to_spark_dsg` when present.
    Each undirected object edge becomes both directions.
    """
    dsg = _spark_dsg()
    layer = G.get_layer(dsg.DsgLayers.OBJECTS)
    nodes = sorted(layer.nodes, key=lambda n: n.id.value)
    ids, names, pos, size, rot, vl, text = [], [], [], [], [], [], []
    index = {}
    for k, node in enumerate(nodes):
        a = node.attributes
        md = {}
        if hasattr(a, "metadata") and hasattr(a.metadata, "get"):
            md = a.metadata.get() or {}
        index[node.id.value] = k
        ids.append(str(md.get("sga_id", str(node.id))))
        names.append(str(a.name or getattr(a, "semantic_label", "")))
        pos.append(np.asarray(a.position, dtype=np.float64).reshape(3))
        size.append(np.asarray(a.bounding_box.dimensions, np.float64).reshape(3))
        rot.append(np.asarray(md.get("rot", [0.0, 0.0, 0.0, 1.0]), np.float64))
        feat = np.asarray(getattr(a, "semantic_feature", np.zeros((0, 1))))
        if feat.size:
            vl.append(feat.reshape(-1).astype(np.float64))
        if "text" in md:
            text.append(np.asarray(md["text"], np.float64))
    src, dst = [], []
    for e in layer.edges:
        s, t = index[e.source], index[e.target]
        src += [s, t]
        dst += [t, s]
    n = len(nodes)
    return SceneGraph(
        ids=ids,
        names=names,
        pos=np.stack(pos) if n else np.zeros((0, 3)),
        vl=_stack(vl, "vl", n),
        text=_stack(text, "text", n),
        size=np.stack(size) if n else None,
        rot=np.stack(rot) if n else None,
        edge_index=torch.tensor([src, dst], dtype=torch.long).reshape(2, -1),
        meta={"source_format": "spark_dsg"},
    )


SPARK_SUFFIXES = (".sparkdsg", ".bson")  # Spark-DSG's own suffixes; + .dsg.json


def _is_spark_file(path: Path) -> bool:
    return path.suffix in SPARK_SUFFIXES or path.name.endswith(".dsg.json")


SPARK_MAGIC = b"SPARK_DSG"  # near the start of a binary .sparkdsg file
DSG_KEYS = ("nodes", "edges")  # what every Spark-DSG JSON document holds (lists)


def _looks_like_json(path: Path) -> bool:
    """Whether the file starts (after white space) with a JSON object."""
    with open_regular(path, DSG_MAX_BYTES, what="Spark-DSG file") as f:
        return f.read(64).lstrip()[:1] == b"{"


def check_spark_file(path: str | os.PathLike, doc: Any = None) -> None:
    """What a file must be before spark_dsg's native parser sees it: a regular
    file of at most :data:`~sga.data.safe_files.DSG_MAX_BYTES`, and either a
    JSON document (`doc`, parsed by the strict reader) with list-valued
    ``nodes`` and ``edges``, a BSON document whose length prefix is the file's
    size, or a binary ``.sparkdsg`` with its header.

    Raises:
        DataError: naming the file and field.
    """
    path = Path(path)
    if doc is not None:
        got = doc if isinstance(doc, dict) else {}
        bad = [k for k in DSG_KEYS if not isinstance(got.get(k), list)]
        if bad:
            raise DataError(
                "neither a ScanNet-SG topology map (no 'object_nodes') nor a "
                "Spark-DSG graph (lists 'nodes' and 'edges')",
                path=path,
                field=bad[0],
            )
        return
    with open_regular(path, DSG_MAX_BYTES, what="Spark-DSG file") as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(32)
        if size:
            f.seek(size - 1)
        last = f.read(1)
    if SPARK_MAGIC in head[:16]:
        return
    if (
        path.suffix == ".bson"
        and len(head) >= 5
        and int.from_bytes(head[:4], "little") == size
        and last == b"\x00"
    ):
        return
    raise DataError(
        "not a Spark-DSG file (no SPARK_DSG header, not a BSON document of its "
        "size, not a JSON object)",
        path=path,
    )


def read_scene_graph(path: str | os.PathLike) -> SceneGraph:
    """Read a ScanNet-SG `topology_map.json`, or a Spark-DSG file when installed
    (`.sparkdsg`, `.bson`, `.dsg.json`, or a `.json` without `object_nodes`).

    Spark-DSG files are parsed by spark_dsg's own (C++) reader, which sees only
    files that :func:`check_spark_file` passed (size, and JSON of the DSG's
    shape or a binary header); the checks of :mod:`sga.data.io` apply to what
    it returns.

    Raises:
        DataError: naming the file when it cannot be read as either.
    """
    path = Path(path)
    doc = None
    if not _is_spark_file(path) or _looks_like_json(path):
        doc = read_json(path, max_bytes=DSG_MAX_BYTES)
        if isinstance(doc, dict) and "object_nodes" in doc:
            return topology_map_of(doc, path)
    try:
        dsg = _spark_dsg()
    except ImportError:
        raise DataError(
            "not a ScanNet-SG topology map (no 'object_nodes'); Spark-DSG scene "
            "graphs need the optional package spark_dsg (pip install spark-dsg)",
            path=path,
            field="object_nodes",
        ) from None
    check_spark_file(path, doc)  # the native parser sees only checked files
    try:
        G = dsg.DynamicSceneGraph.load(str(path))
    except Exception as e:  # noqa: BLE001 (the bindings raise many kinds)
        raise DataError(f"not a Spark-DSG graph ({e})", path=path) from None
    try:
        g = from_spark_dsg(G)
    except (
        DataError, ValueError, TypeError, AttributeError, KeyError, IndexError,
        RuntimeError,
    ) as e:  # fmt: skip
        raise DataError(f"Spark-DSG objects layer: {e}", path=path) from None
    g.meta["source"] = str(path)
    return g


def write_scene_graph(graph: SceneGraph, path: str | os.PathLike) -> None:
    """Write a topology map (`.json`) or a Spark-DSG file (`.sparkdsg`, `.bson`,
    `.dsg.json`).

    Raises:
        ValueError: another suffix.
    """
    path = Path(path)
    if _is_spark_file(path):
        to_spark_dsg(graph).save(str(path))
    elif path.suffix == ".json":
        write_topology_map(graph, path)
    else:
        raise ValueError(
            f"{path}: write .json (topology map) or a Spark-DSG "
            f"{', '.join((*SPARK_SUFFIXES, '.dsg.json'))} file"
        )


# ---------------------------------------------------------------------------
# PyTorch Geometric


def to_pyg(
    graph: SceneGraph, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST
) -> Any:
    """One graph as `torch_geometric.data.Data` (float32).

    Fields: `pos` `[N, 3]`, `x` `[N, Dv + Dt]` (vl and text concatenated, the
    parts that exist; `[N, 0]` when neither does), `vl` `[N, Dv]`, `text`
    `[N, Dt]`, `box_size` `[N, 3]` (`Data.size` is a method), `rot` `[N, 4]`,
    `edge_index` `[2, E]` (the graph's, or kNN edges built with `k`/`max_dist`
    when it has none), `ids`, `names`.
    """
    from torch_geometric.data import Data

    pos = graph.pos.float()
    parts = [
        getattr(graph, f).float()
        for f in ("vl", "text")
        if getattr(graph, f) is not None
    ]
    ei = (
        graph.edge_index
        if graph.edge_index is not None
        else knn_edges(pos, k, max_dist)
    )
    data = Data(
        x=torch.cat(parts, dim=1) if parts else pos.new_zeros(len(pos), 0),
        pos=pos,
        box_size=graph.size.float(),
        rot=graph.rot.float(),
        edge_index=ei.clone(),
        num_nodes=graph.num_nodes,
    )
    for f in ("vl", "text"):
        if getattr(graph, f) is not None:
            data[f] = getattr(graph, f).float()
    data.ids, data.names = list(graph.ids), list(graph.names)
    return data


def to_graph_pair(
    graph0: SceneGraph,
    graph1: SceneGraph,
    matches0: torch.Tensor | np.ndarray | None = None,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    dims: dict[str, int] | None = None,
) -> Any:
    """A :class:`~sga.data.pair.GraphPair` of two graphs (kNN edges built here).

    A graph without vl or text features (None or 0 columns) gets zeros of the
    other graph's width (or `dims[name]`) and a False `{name}_mask` on its nodes
    (the other graph's mask is True): a model with ``learn_missing`` reads the
    feature as absent, one without refuses it. `matches0` `[M]` (index into
    graph 1, -1 = none) defaults to all -1.

    Raises:
        DataError: a modality neither graph has, with no width in `dims`.
    """
    dims = dict(dims or {})
    graphs = (graph0, graph1)
    for name in MODALITIES:  # a modality one graph lacks: the other's width
        have = [g for g in graphs if g.has(name)]
        if have and len(have) < 2:
            dims[name] = int(getattr(have[0], name).shape[1])
        elif not have and name not in dims:
            raise DataError(f"neither graph has {name} features", field=name)
    masks = [name for name in MODALITIES if not all(g.has(name) for g in graphs)]
    a, b = (graph_data(g, k, max_dist, dims, masks) for g in graphs)
    m = (
        torch.full((graph0.num_nodes,), -1, dtype=torch.long)
        if matches0 is None
        else torch.as_tensor(np.asarray(matches0), dtype=torch.long).reshape(-1)
    )
    if m.numel() != graph0.num_nodes:
        raise DataError(
            f"{m.numel()} matches for {graph0.num_nodes} nodes", field="matches0"
        )
    return GraphPair(
        **{f"{key}0": v for key, v in a.to_dict().items()},
        **{f"{key}1": v for key, v in b.to_dict().items()},
        matches0=m,
    )


def _present(pair: Any, name: str, side: str) -> torch.Tensor | None:
    """A side's features of a modality, None where it has none (absent or all
    masked as missing: :func:`to_graph_pair`)."""
    if f"{name}{side}" not in pair:
        return None
    mask = pair.get(f"{name}_mask{side}")
    if mask is not None and not bool(mask.any()):
        return None
    return pair[f"{name}{side}"]


def graphs_from_pair(pair: Any) -> tuple[SceneGraph, SceneGraph, torch.Tensor]:
    """(graph0, graph1, matches0 `[M]`) of one :class:`~sga.data.pair.GraphPair`.

    Node ids are the indices ("0", "1", ...); names are empty (pairs carry none).
    """
    out = []
    for s in (0, 1):
        pos = pair[f"pos{s}"]
        n = pos.shape[0]
        out.append(
            SceneGraph(
                ids=[str(i) for i in range(n)],
                names=[""] * n,
                pos=pos,
                vl=_present(pair, "vl", s),
                text=_present(pair, "text", s),
                size=pair[f"size{s}"] if f"size{s}" in pair else None,
                edge_index=pair[f"edge_index{s}"] if f"edge_index{s}" in pair else None,
                meta={
                    k: pair[k]
                    for k in ("task", "group", f"scene{s}", "frame_id")
                    if k in pair
                },
            )
        )
    return out[0], out[1], pair.matches0.clone()


def split_pair(pair: Any) -> tuple[Any, Any, torch.Tensor]:
    """A GraphPair as two plain PyG `Data` graphs (`x` = vl ++ text) + matches0."""
    g0, g1, m = graphs_from_pair(pair)
    return to_pyg(g0), to_pyg(g1), m
