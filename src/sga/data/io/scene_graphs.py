"""Any scene-graph file in, by its suffix: a topology map (``.json``), a Spark-DSG
file (``.sparkdsg``, ``.bson``, ``.dsg.json``, or a ``.json`` holding a DSG), a
Matterport3D ``.house`` annotation; and out.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

from sga.data.durable import file_mode, fsync_dir
from sga.data.errors import DataError, DataWarning
from sga.data.io.json_files import read_json
from sga.data.io.labelspace import (
    DEFAULT_LAYERS,
    LabelSpace,
    layer_ids,
    read_labelspace,
)
from sga.data.io.mp3d_house import HOUSE_SUFFIX, read_house
from sga.data.io.spark_dsg import dsg_json_graph, from_spark_dsg, to_spark_dsg
from sga.data.io.spark_files import (
    SPARK_SUFFIXES,
    _is_spark_file,
    _looks_like_json,
    check_spark_file,
)
from sga.data.io.topology_map import topology_map_of, write_topology_map
from sga.data.safe_files import DSG_MAX_BYTES
from sga.data.scene_graph import SceneGraph


def _installed_spark_dsg() -> Any | None:
    try:
        import spark_dsg
    except ImportError:
        return None
    return spark_dsg


@contextlib.contextmanager
def _native_stdout_to_stderr() -> Iterator[None]:
    """File descriptor 1 pointed at 2 for a while: spark-dsg's C++ code prints
    its warnings ("outdated encoding") on stdout, where a command's JSON lines
    go (``sga.relocalize``, ``sga.align``). Process-wide: what another thread
    prints meanwhile goes to stderr too."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def read_scene_graph(
    path: str | os.PathLike,
    labelspace: LabelSpace | str | os.PathLike | None = None,
    layers: Sequence[str] = DEFAULT_LAYERS,
    vocabulary: str = "mpcat40",
) -> SceneGraph:
    """Read a scene-graph file of any supported format.

    - a ScanNet-SG ``topology_map.json`` (a ``.json`` with ``object_nodes``);
    - a Spark-DSG / Hydra graph: JSON is read by spark-dsg when it is installed,
      and directly (:func:`~sga.data.io.spark_dsg.dsg_json_graph`) when it is
      not, or when spark-dsg refuses the file (Hydra writes files with an edge to
      a node they do not hold; a :class:`~sga.data.errors.DataWarning` says
      which reader was used and why). Binary ``.sparkdsg`` / ``.bson`` need
      spark-dsg; its native parser sees only files that
      :func:`~sga.data.io.spark_dsg.check_spark_file` passed;
    - a Matterport3D ``.house`` annotation (:func:`~sga.data.io.mp3d_house.read_house`).

    Args:
        path: the file.
        labelspace: names of the integer semantic labels (a
            :class:`~sga.data.io.labelspace.LabelSpace` or a file for
            :func:`~sga.data.io.labelspace.read_labelspace`); Spark-DSG: before
            the file's own; ``.house``: its ``object_labels`` choose the classes.
        layers: Spark-DSG layers to read (``objects``, ``places``, ``rooms``,
            ``buildings``).
        vocabulary: ``.house`` names: ``mpcat40`` or ``raw`` categories.

    Raises:
        DataError: naming the file (and field) when it cannot be read.
    """
    path = Path(path)
    if labelspace is not None and not isinstance(labelspace, LabelSpace):
        labelspace = read_labelspace(labelspace)
    layers = tuple(layers)
    layer_ids(layers)
    if path.suffix == HOUSE_SUFFIX:
        g = read_house(path, vocabulary, labelspace)
        g.meta["source"] = str(path)
        return g
    doc = None
    if not _is_spark_file(path) or _looks_like_json(path):
        doc = read_json(path, max_bytes=DSG_MAX_BYTES)
        if isinstance(doc, dict) and "object_nodes" in doc:
            return topology_map_of(doc, path)
    check_spark_file(path, doc)  # the native parser sees only checked files
    dsg = _installed_spark_dsg()
    if dsg is None and doc is None:
        raise DataError(
            "binary Spark-DSG files need the optional package spark_dsg "
            "(pip install spark-dsg)",
            path=path,
        )
    g = None
    if dsg is not None:
        try:
            with _native_stdout_to_stderr():
                G = dsg.DynamicSceneGraph.load(str(path))
        except Exception as e:  # noqa: BLE001 (the bindings raise many kinds)
            if doc is None:
                raise DataError(f"not a Spark-DSG graph ({e})", path=path) from None
            warnings.warn(
                f"{path}: spark-dsg refuses the file ({str(e)[:200]}); its "
                "JSON is read directly",
                DataWarning,
                stacklevel=2,
            )
        else:
            try:
                g = from_spark_dsg(G, labelspace, layers, str(path))
            except (
                DataError, ValueError, TypeError, AttributeError, KeyError,
                IndexError, RuntimeError,
            ) as e:  # fmt: skip
                raise DataError(f"Spark-DSG objects layer: {e}", path=path) from None
    if g is None:
        g = dsg_json_graph(doc, path, labelspace, layers)
    g.meta["source"] = str(path)
    return g


def _save_spark(G: Any, path: Path) -> None:
    """spark-dsg's own writer, crash-safely: it picks the format by suffix, so it
    writes a temporary of the same suffix beside `path`, fsynced, renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    try:
        G.save(tmp)
        os.chmod(tmp, file_mode(path))
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_scene_graph(
    graph: SceneGraph,
    path: str | os.PathLike,
    form: Literal["topology_map", "spark_dsg"] | None = None,
    **spark: Any,
) -> None:
    """Write a topology map or a Spark-DSG file, crash-safely.

    Args:
        graph: the graph.
        path: the file; its suffix chooses the form unless `form` does:
            ``.json`` a topology map, ``.sparkdsg`` / ``.bson`` / ``.dsg.json``
            Spark-DSG.
        form: ``"spark_dsg"`` writes Spark-DSG JSON under a plain ``.json``.
        spark: for :func:`~sga.data.io.spark_dsg.to_spark_dsg` (label space,
            node and graph metadata).

    Raises:
        ValueError: another suffix, or `spark` options for a topology map.
    """
    path = Path(path)
    if form is None:
        form = "spark_dsg" if _is_spark_file(path) else "topology_map"
    if form == "spark_dsg" and (_is_spark_file(path) or path.suffix == ".json"):
        _save_spark(to_spark_dsg(graph, **spark), path)
    elif form == "topology_map" and path.suffix == ".json" and not spark:
        write_topology_map(graph, path)
    else:
        raise ValueError(
            f"{path}: write .json (topology map) or a Spark-DSG "
            f"{', '.join((*SPARK_SUFFIXES, '.dsg.json'))} file (Spark-DSG options "
            "need a Spark-DSG file)"
        )
