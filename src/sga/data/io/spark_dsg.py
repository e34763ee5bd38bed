"""Spark-DSG (Hydra's dynamic scene graphs): the objects layer to a SceneGraph and
back, and the gate a file passes before spark-dsg's own parser sees it.
N: nodes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.io.nx_graphs import _stack
from sga.data.safe_files import DSG_MAX_BYTES, open_regular
from sga.data.scene_graph import SceneGraph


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
