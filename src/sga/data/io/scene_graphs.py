"""Any scene-graph file in, by its suffix: a topology map (``.json``) or a Spark-DSG
file (``.sparkdsg``, ``.bson``, ``.dsg.json``); and out.
"""

from __future__ import annotations

import os
from pathlib import Path

from sga.data.errors import DataError
from sga.data.io.json_files import read_json
from sga.data.io.spark_dsg import (
    SPARK_SUFFIXES,
    _is_spark_file,
    _looks_like_json,
    _spark_dsg,
    check_spark_file,
    from_spark_dsg,
    to_spark_dsg,
)
from sga.data.io.topology_map import topology_map_of, write_topology_map
from sga.data.safe_files import DSG_MAX_BYTES
from sga.data.scene_graph import SceneGraph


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
