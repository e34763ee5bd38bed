"""Matterport3D ``.house`` annotations (text format ``ASCII 1.1``) as a SceneGraph.
N: objects.

The lines read are ``C`` (a category: its index, the raw category name with ``#``
for spaces, and its mpcat40 index and name) and ``O`` (an object: index,
region, category, centre, two box axes, three half extents). An object becomes
a node at its box centre, with the oriented box's size (twice the half
extents) and orientation (the two axes and their cross product), named in the
chosen vocabulary: ``mpcat40`` (``cabinet``, the 40 classes Hydra's MP3D graphs
use) or ``raw`` (``kitchen cabinet``, the annotators' words; ``unknown`` falls
back to the mpcat40 name). Its mpcat40 index
goes to ``meta["semantic_labels"]`` either way, which is what a ground truth
between the two vocabularies can use.

The room's structure and the unlabelled (mpcat40 void, wall, floor, ceiling,
unlabeled) are left out; with a label space that lists ``object_labels``
(Hydra's mpcat40 YAML), only those classes are read.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Literal

import numpy as np

from sga.data.errors import DataError, DataWarning
from sga.data.io.labelspace import VOCABULARIES, LabelSpace, label_text
from sga.data.safe_files import read_text
from sga.data.scene_graph import UPRIGHT, SceneGraph, matrix_to_quat

HOUSE_SUFFIX = ".house"
HOUSE_MAX_BYTES = 256 << 20  # a .house file (real: <= 30 MB)
MAX_HOUSE_OBJECTS = 1 << 20
#: mpcat40 classes that are not objects: void, wall, floor, ceiling, unlabeled
HOUSE_STRUCTURE = frozenset({0, 1, 2, 17, 41})
_C_FIELDS = 6  # fields of a C line that are read
_O_FIELDS = 16  # fields of an O line that are read (more may follow)


def _floats(parts: list[str], path: Path, line: int) -> np.ndarray:
    try:
        a = np.array([float(x) for x in parts], dtype=np.float64)
    except ValueError:
        raise DataError("expected numbers", path=path, field=f"line {line}") from None
    if not np.isfinite(a).all():
        raise DataError("contains NaN or Inf", path=path, field=f"line {line}")
    return a


def _int(x: str, path: Path, line: int) -> int:
    try:
        return int(x)
    except ValueError:
        raise DataError(
            f"'{x[:40]}' is not an integer", path=path, field=f"line {line}"
        ) from None


def _rotation(a0: np.ndarray, a1: np.ndarray, path: Path, line: int) -> np.ndarray:
    """The right-handed rotation whose first two columns are the box axes."""
    n0 = np.linalg.norm(a0)
    if n0 < 1e-9:
        raise DataError("box axis of length 0", path=path, field=f"line {line}")
    x = a0 / n0
    y = a1 - x * (x @ a1)  # Gram-Schmidt: annotations are orthogonal to ~1e-6
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise DataError("box axes are parallel", path=path, field=f"line {line}")
    y /= ny
    return np.stack([x, y, np.cross(x, y)], axis=1)


def read_house(
    path: str | os.PathLike,
    vocabulary: Literal["mpcat40", "raw"] = "mpcat40",
    labelspace: LabelSpace | None = None,
) -> SceneGraph:
    """The objects of a Matterport3D ``.house`` file (module docstring).

    Raises:
        DataError: naming the file and line: not a ``.house`` file, a line
            with too few fields or fields that are not numbers, an object of
            an unknown category, a degenerate box.
        ValueError: an unknown `vocabulary`.
    """
    if vocabulary not in VOCABULARIES:
        raise ValueError(f"vocabulary {vocabulary!r}: choose from {VOCABULARIES}")
    path = Path(path)
    text = read_text(path, HOUSE_MAX_BYTES, what=".house file")
    lines = text.splitlines()
    if not lines or not lines[0].startswith("ASCII"):
        raise DataError("not a Matterport3D .house file (no 'ASCII' header)", path=path)
    categories: dict[int, tuple[str, int, str]] = {}
    objects = []
    for k, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts or parts[0] not in ("C", "O"):
            continue
        if parts[0] == "C":
            if len(parts) < _C_FIELDS:
                raise DataError(
                    f"a C line needs {_C_FIELDS} fields", path=path, field=f"line {k}"
                )
            categories[_int(parts[1], path, k)] = (
                parts[3],
                _int(parts[4], path, k),
                parts[5],
            )
        else:
            if len(parts) < _O_FIELDS:
                raise DataError(
                    f"an O line needs {_O_FIELDS} fields", path=path, field=f"line {k}"
                )
            if len(objects) >= MAX_HOUSE_OBJECTS:
                raise DataError(f"more than {MAX_HOUSE_OBJECTS} objects", path=path)
            objects.append((k, parts))
    keep_classes = None if labelspace is None else labelspace.object_labels
    ids, names, pos, size, rot, labels = [], [], [], [], [], []
    unlabelled = 0
    for k, parts in objects:
        cat = _int(parts[3], path, k)
        if cat < 0:
            unlabelled += 1
            continue
        if cat not in categories:
            raise DataError(
                f"category {cat} has no C line", path=path, field=f"line {k}"
            )
        raw, mpcat, mpname = categories[cat]
        if mpcat in HOUSE_STRUCTURE or (
            keep_classes is not None and mpcat not in keep_classes
        ):
            continue
        v = _floats(parts[4:16], path, k)
        if (v[9:12] < 0).any():
            raise DataError("negative box extent", path=path, field=f"line {k}")
        ids.append(parts[1])
        raw = "" if label_text(raw) in ("unknown", "") else raw
        names.append(label_text(raw if vocabulary == "raw" and raw else mpname))
        pos.append(v[0:3])
        size.append(2.0 * v[9:12])
        rot.append(matrix_to_quat(_rotation(v[3:6], v[6:9], path, k)))
        labels.append(mpcat)
    if unlabelled:
        warnings.warn(
            f"{path}: skipped {unlabelled} objects without a category",
            DataWarning,
            stacklevel=2,
        )
    n = len(ids)
    return SceneGraph(
        ids=ids,
        names=names,
        pos=np.stack(pos) if n else np.zeros((0, 3)),
        size=np.stack(size) if n else np.zeros((0, 3)),
        rot=np.stack(rot) if n else np.zeros((0, 4)),
        meta={
            "source_format": "mp3d_house",
            UPRIGHT: True,  # Matterport3D houses: z is up
            "vocabulary": vocabulary,
            "semantic_labels": labels,
        },
    )
