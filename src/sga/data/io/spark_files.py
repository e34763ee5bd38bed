"""Which files are Spark-DSG, and the gate a file passes before spark-dsg's own
(native) parser sees it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from sga.data.errors import DataError
from sga.data.safe_files import DSG_MAX_BYTES, open_regular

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
