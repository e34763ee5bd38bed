"""NYU40 class names (ScanNet v2 label map) and majority labels. V: points."""

from __future__ import annotations

import numpy as np

from sga.data.errors import DataError

#: NYU40 class names by id (index 0 = unannotated), spelled as in ScanNet's
#: `scannetv2-labels.combined.tsv` (column `nyu40class`, including its
#: "refridgerator").
NYU40_NAMES: tuple[str, ...] = (
    "unannotated",
    "wall",
    "floor",
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "blinds",
    "desk",
    "shelves",
    "curtain",
    "dresser",
    "pillow",
    "mirror",
    "floor mat",
    "clothes",
    "ceiling",
    "books",
    "refridgerator",
    "television",
    "paper",
    "towel",
    "shower curtain",
    "box",
    "whiteboard",
    "person",
    "night stand",
    "toilet",
    "sink",
    "lamp",
    "bathtub",
    "bag",
    "otherstructure",
    "otherfurniture",
    "otherprop",
)

#: labels of the room's structure ("stuff"): seen in pieces, their box centre
#: says where the visible piece is, not where the object is
STRUCTURE_LABELS: frozenset[str] = frozenset({"wall", "floor", "ceiling"})


def nyu40_name(label: int) -> str:
    """Class name of a NYU40 id (0..40)."""
    if not 0 <= int(label) < len(NYU40_NAMES):
        raise DataError(f"NYU40 id {label} outside 0..40", field="sem_labels")
    return NYU40_NAMES[int(label)]


def instance_names(
    instance_ids: np.ndarray, sem_labels: np.ndarray, ignore_id: int = 0
) -> dict[int, str]:
    """Majority NYU40 class name per instance id.

    Args:
        instance_ids: instance id per point `[V]`.
        sem_labels: NYU40 id per point `[V]`.
        ignore_id: the unannotated instance id, left out.

    Returns:
        instance id -> class name (majority over its points; ties to the lower id).
    """
    ins = np.asarray(instance_ids).reshape(-1).astype(np.int64)
    sem = np.asarray(sem_labels).reshape(-1).astype(np.int64)
    if ins.shape != sem.shape:
        raise DataError(
            f"{ins.size} instance ids for {sem.size} labels", field="sem_labels"
        )
    if sem.size and (sem.min() < 0 or sem.max() >= len(NYU40_NAMES)):
        raise DataError("NYU40 ids outside 0..40", field="sem_labels")
    out: dict[int, str] = {}
    for i in np.unique(ins):
        if i == ignore_id:
            continue
        counts = np.bincount(sem[ins == i], minlength=len(NYU40_NAMES))
        out[int(i)] = NYU40_NAMES[int(counts.argmax())]
    return out
