"""Frame streams for relocalisation: one frame graph per JSONL line (stdin or a
file) or per file of a folder, each with its optional odometry and timestamp.

A line (or a ``.json`` file) is a topology map (:mod:`sga.data.io.topology_map`)
with two optional keys beside ``object_nodes``:

- ``odom``: 4x4 (a list of 4 lists of 4 numbers), the frame's pose in the
  previous frame (a rigid motion);
- ``t``: the timestamp (a number);
- ``name``: the frame's name in the answer (default: the line number or file).

A folder is read in name order; its files may also be Spark-DSG graphs (no
``odom`` then). Each line is bounded (:data:`LINE_MAX_BYTES`), read strictly
(:func:`~sga.data.io.json_files.parse_json`), and a bad one is a
:class:`~sga.data.errors.DataError` naming the line and field.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from sga.data.errors import DataError
from sga.data.io.json_files import parse_json
from sga.data.io.topology_map import topology_map_of
from sga.data.safe_files import JSON_MAX_BYTES
from sga.data.scene_graph import SceneGraph

LINE_MAX_BYTES = 16 << 20  # one frame graph of a JSONL stream
FRAME_SUFFIXES = (".json",)  # a folder's frame files (+ Spark-DSG's)


@dataclass
class Frame:
    """One frame of a stream.

    Attributes:
        graph: the frame graph, in its own frame.
        odom: `[4, 4]` its pose in the previous frame, or None.
        t: its timestamp, or None.
        name: its name in the answers.
    """

    graph: SceneGraph
    odom: np.ndarray | None
    t: float | None
    name: str


def _odom(x: Any, where: str) -> np.ndarray | None:
    if x is None:
        return None
    try:
        T = np.array(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(
            "must be a 4x4 list of numbers", path=where, field="odom"
        ) from None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise DataError("must be a finite 4x4 matrix", path=where, field="odom")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise DataError("is not a rigid motion", path=where, field="odom")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise DataError("last row must be 0 0 0 1", path=where, field="odom")
    return T


def frame_of(doc: Any, where: str, default_name: str) -> Frame:
    """A frame of a parsed line or file (module docstring).

    Raises:
        DataError: naming `where` and the field.
    """
    if not isinstance(doc, dict):
        raise DataError("a frame is a JSON object", path=where)
    t = doc.get("t")
    if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)):
        raise DataError("must be a number", path=where, field="t")
    name = doc.get("name", default_name)
    if not isinstance(name, str | int) or isinstance(name, bool):
        raise DataError("must be a string", path=where, field="name")
    graph = topology_map_of(doc, where)
    graph.meta["source"] = where
    return Frame(graph, _odom(doc.get("odom"), where), t, str(name))


def frames_of_lines(lines: Iterable[bytes], source: str = "stdin") -> Iterator[Frame]:
    """Frames of a JSONL stream; blank lines are skipped.

    Raises:
        DataError: a line longer than :data:`LINE_MAX_BYTES`, not UTF-8, or not
            a frame (naming ``<source> line <n>``).
    """
    for n, line in enumerate(lines, start=1):
        where = f"{source} line {n}"
        if len(line) > LINE_MAX_BYTES:
            raise DataError(f"longer than {LINE_MAX_BYTES} bytes", path=where)
        if not line.strip():
            continue
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError as e:
            raise DataError(f"not UTF-8 text ({e})", path=where) from None
        yield frame_of(parse_json(text, where), where, str(n - 1))


def bounded_lines(stream: BinaryIO, max_bytes: int = LINE_MAX_BYTES) -> Iterator[bytes]:
    """The lines of a binary stream, each read with a bound: a line past
    `max_bytes` is returned cut at `max_bytes + 1` bytes (so the reader refuses
    it) and the rest of it is skipped, never held in memory."""
    while True:
        line = stream.readline(max_bytes + 1)
        if not line:
            return
        if len(line) > max_bytes and not line.endswith(b"\n"):
            while (rest := stream.readline(1 << 20)) and not rest.endswith(b"\n"):
                pass
        yield line


def frames_of_folder(
    folder: str | os.PathLike, read: Callable[[Path], SceneGraph] | None = None
) -> Iterator[Frame]:
    """The frames of a folder's graph files in name order (module docstring);
    `read` reads a file that is not a topology-map frame (default:
    :func:`~sga.data.io.read_scene_graph`; a command passes its reading
    options: the label space, the layers, the vocabulary)."""
    from sga.data.io.json_files import read_json
    from sga.data.io.scene_graphs import read_scene_graph
    from sga.data.io.spark_files import _is_spark_file

    read = read_scene_graph if read is None else read

    folder = Path(folder)
    files = sorted(
        p for p in folder.iterdir() if p.suffix in FRAME_SUFFIXES or _is_spark_file(p)
    )
    if not files:
        raise DataError("holds no frame files (.json, Spark-DSG)", path=folder)
    for p in files:
        if p.suffix == ".json" and not _is_spark_file(p):
            doc = read_json(p, max_bytes=JSON_MAX_BYTES)
            if isinstance(doc, dict) and "object_nodes" in doc:
                yield frame_of(doc, str(p), p.stem)
                continue
        yield Frame(read(p), None, None, p.stem)
