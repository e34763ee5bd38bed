"""Label spaces: the names of a robot mapper's integer semantic labels, and the
layers of its graphs a user may read.

A Hydra / Spark-DSG object carries ``semantic_label`` (an integer) and a ``name``
that is the node's symbol (``O(11)``), not a label. The label names come from, in
this order (:func:`label_name`):

1. a label space the user gives (:func:`read_labelspace`): Hydra's YAML
   (``label_names: [{label: 3, name: chair}, ...]``, optionally
   ``object_labels``), a JSON object ``{"3": "chair"}`` or list of
   ``[3, "chair"]`` pairs, or a CSV of ``id,name`` rows;
2. the label space stored in the file (Spark-DSG >= 1.1 metadata
   ``labelspaces: {"_l2p0": [[3, "chair"], ...]}``, :func:`labelspace_of_metadata`);
3. none: the label is named ``label 3`` and the reader says so.

Names are turned into text as a person would write them: ``chest_of_drawers``
becomes ``chest of drawers`` (:func:`label_text`), which is what SBERT reads.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sga.data.errors import DataError
from sga.data.safe_files import read_text

LABELSPACE_MAX_BYTES = 4 << 20  # a label space file (real: <= 2 kB)
MAX_LABELS = 1 << 16  # labels a label space may name
MAX_NAME_CHARS = 200  # characters of one label name
OBJECTS_LAYER = 2  # Spark-DSG's objects layer id (DsgLayers.OBJECTS)
#: layers a user may choose, by Spark-DSG's layer ids (DsgLayers)
LAYERS = {"objects": OBJECTS_LAYER, "places": 3, "rooms": 4, "buildings": 5}
DEFAULT_LAYERS = ("objects",)
#: the vocabularies of a Matterport3D annotation's object names
VOCABULARIES = ("mpcat40", "raw")


@dataclass(frozen=True)
class LabelSpace:
    """Integer semantic labels and their names.

    Attributes:
        names: label id -> name as written in the source (``chest_of_drawers``).
        object_labels: the labels that are objects (Hydra's ``object_labels``),
            or None when the source does not say.
        source: where it was read from (a file, or ``file metadata``).
    """

    names: dict[int, str]
    object_labels: frozenset[int] | None = None
    source: str = ""

    def name(self, label: int) -> str | None:
        """The text of `label` (:func:`label_text`), or None when unnamed."""
        got = self.names.get(int(label))
        return None if got is None else label_text(got)


def layer_ids(layers: Sequence[str]) -> tuple[int, ...]:
    """Spark-DSG layer ids of layer names (:data:`LAYERS`).

    Raises:
        ValueError: an unknown name.
    """
    bad = [x for x in layers if x not in LAYERS]
    if bad or not layers:
        raise ValueError(f"layers {list(layers)}: choose from {sorted(LAYERS)}")
    return tuple(LAYERS[x] for x in layers)


def label_text(name: str) -> str:
    """A label name as text: underscores, ``#`` and runs of white space become
    one space (``chest_of_drawers`` -> ``chest of drawers``)."""
    return re.sub(r"[\s_#]+", " ", name).strip()


def _label(x: Any, path: Path, field: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int | str):
        raise DataError(f"label id {x!r} is not an integer", path=path, field=field)
    try:
        v = int(x)
    except ValueError:
        raise DataError(
            f"label id {x!r} is not an integer", path=path, field=field
        ) from None
    if not 0 <= v < 1 << 31:
        raise DataError(f"label id {v} is out of range", path=path, field=field)
    return v


def _name(x: Any, path: Path, field: str) -> str:
    if not isinstance(x, str) or not x.strip():
        raise DataError(f"label name {x!r} is not a string", path=path, field=field)
    if len(x) > MAX_NAME_CHARS:
        raise DataError(
            f"label name longer than {MAX_NAME_CHARS} characters",
            path=path,
            field=field,
        )
    return x.strip()


def _pairs(items: Any, path: Path, field: str) -> dict[int, str]:
    """id -> name from a mapping, a list of pairs or a list of {label, name}."""
    if isinstance(items, Mapping):
        items = list(items.items())
    if not isinstance(items, list):
        raise DataError("expected a list or a mapping", path=path, field=field)
    if len(items) > MAX_LABELS:
        raise DataError(f"more than {MAX_LABELS} labels", path=path, field=field)
    out: dict[int, str] = {}
    for k, item in enumerate(items):
        where = f"{field}[{k}]"
        if isinstance(item, dict):
            if "label" not in item or "name" not in item:
                raise DataError("needs 'label' and 'name'", path=path, field=where)
            label, name = item["label"], item["name"]
        elif isinstance(item, list | tuple) and len(item) == 2:
            label, name = item
        else:
            raise DataError(
                "expected {label, name} or [label, name]", path=path, field=where
            )
        label = _label(label, path, where)
        if label in out:
            raise DataError(f"label {label} named twice", path=path, field=where)
        out[label] = _name(name, path, where)
    return out


def _yaml(text: str, path: Path) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise DataError(f"not valid YAML ({str(e)[:200]})", path=path) from None
    except RecursionError:
        raise DataError("YAML nested too deeply", path=path) from None


def _csv(text: str, path: Path) -> dict[int, str]:
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if rows and not rows[0][0].strip().lstrip("-").isdigit():
        rows = rows[1:]  # a header row ("id,name")
    pairs = []
    for k, r in enumerate(rows):
        if len(r) < 2:
            raise DataError("expected 'id,name'", path=path, field=f"row {k + 1}")
        pairs.append([r[0].strip(), r[1]])
    return _pairs(pairs, path, "rows")


def read_labelspace(path: str | os.PathLike) -> LabelSpace:
    """Read a label space file: Hydra YAML, JSON or CSV (module docstring).

    Raises:
        DataError: naming the file and field: not one of the formats, a label
            that is not an integer, a label named twice, an empty name.
    """
    path = Path(path)
    text = read_text(path, LABELSPACE_MAX_BYTES, what="label space")
    if path.suffix.lower() == ".csv":
        return LabelSpace(_csv(text, path), source=str(path))
    if path.suffix.lower() == ".json":
        from sga.data.io.json_files import read_json

        doc = read_json(path, max_bytes=LABELSPACE_MAX_BYTES)
    else:  # YAML is a superset of JSON
        doc = _yaml(text, path)
    objects = None
    if isinstance(doc, dict) and "label_names" in doc:
        names = _pairs(doc["label_names"], path, "label_names")
        if doc.get("object_labels") is not None:
            got = doc["object_labels"]
            if not isinstance(got, list) or len(got) > MAX_LABELS:
                raise DataError("expected a list", path=path, field="object_labels")
            objects = frozenset(_label(x, path, "object_labels") for x in got)
    elif isinstance(doc, dict | list):
        names = _pairs(doc, path, "(root)")
    else:
        raise DataError(
            "not a label space (Hydra YAML with 'label_names', a JSON object of "
            "id -> name, a list of [id, name] pairs, or a CSV of id,name)",
            path=path,
            field="label_names",
        )
    if not names:
        raise DataError("names no label", path=path, field="label_names")
    return LabelSpace(names, objects, str(path))


def labelspace_of_metadata(
    metadata: Any, path: str | os.PathLike, layer: int = OBJECTS_LAYER
) -> LabelSpace | None:
    """The label space a Spark-DSG file stores for `layer` (partition 0), if any.

    Raises:
        DataError: a stored label space that is not a list of ``[id, name]``.
    """
    if not isinstance(metadata, Mapping):  # spark-dsg gives a mappingproxy
        return None
    spaces = metadata.get("labelspaces")
    if not isinstance(spaces, Mapping):
        return None
    key = f"_l{layer}p0"
    if key not in spaces:
        return None
    path = Path(path)
    names = _pairs(spaces[key], path, f"metadata.labelspaces.{key}")
    return LabelSpace(names, source=f"{path} (metadata)")
