"""What an index folder holds: its format number, the parameters' ranges, the
encoder fingerprint and one segment's arrays.

T_s: scenes of a segment, R_s: their nodes, Dc/D/F: CLS, descriptor and
prior-feature widths.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the format itself needs no torch
    from torch import nn

INDEX_FORMAT = 1


KINDS = ("auto", "flat", "ivf", "hnsw")


HNSW_MIN = 50_000  # "auto": HNSW from this many stored scenes on (bench_index.py)


# IVF cells scanned per query; bench_index.py, recall@20 against exact search on
# CLS vectors of rooms of 3 scans: 1.00 at 10^4, 0.98 at 10^5, 0.94 at 10^6
NPROBE = 128


HNSW_M = 16  # HNSW links per scene and level (2 M on the base level)


EF_CONSTRUCTION = 40  # HNSW candidates kept while inserting


# HNSW candidates kept per query; bench_index.py, recall@20 as above: 1.00 at
# 10^4, 0.98 at 10^5 (1.3 ms), 0.91 at 10^6 (2.1 ms; 512 gives 0.97 in 3.5 ms)
EF_SEARCH = 256


# the ranges an index file's parameters must lie in (SECURITY.md): beyond them a
# search would allocate for nothing (FAISS keeps ef_search candidates per query)
EF_SEARCH_MAX = 1 << 14


NPROBE_MAX = 1 << 16


WIDTH_MAX = 1 << 16  # CLS, descriptor and prior-feature widths


POS_MAX = 1e6  # |stored position| in metres


ENCODER_ID = re.compile(r"[0-9a-f]{16}")  # what encoder_id returns


NODE_DTYPE = np.float16  # stored descriptors / prior features


NORM_TOL = 1e-3  # |1 - ||cls||| allowed for a stored CLS vector


SEGMENT_NAME = "seg-{:05d}"


def encoder_id(encoder: nn.Module) -> str:
    """A fingerprint of an encoder's weights: an index's node descriptors are
    only valid for the encoder that made them."""
    h = hashlib.sha256()
    for name, t in sorted(encoder.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().float().numpy().tobytes())
    return h.hexdigest()[:16]


@dataclass
class StoredGraphs:
    """The graphs of one segment's scenes (:mod:`sga.index.graphs`)."""

    ids: list[str]  # [R_s]
    labels: list[str]  # [R_s]
    upright: list[bool]  # [T_s]
    size: np.ndarray  # [R_s, 3] float32
    text: np.ndarray | None  # [R_s, Dt] float16
    vl: np.ndarray | None  # [R_s, Dv] float16

    def arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The segment files: arrays by name and the ``nodes`` document."""
        arrays = {"size": self.size}
        for name in ("text", "vl"):
            if (a := getattr(self, name)) is not None:
                arrays[name] = a
        doc = {"ids": self.ids, "labels": self.labels, "upright": self.upright}
        return arrays, {"nodes": doc}


@dataclass
class Segment:
    """Arrays of one segment (memory-mapped when loaded, in memory when added)."""

    cls: np.ndarray  # [T_s, Dc] float32
    names: list[str]
    ptr: np.ndarray  # [T_s + 1] int64
    desc: np.ndarray  # [R_s, D]
    pos: np.ndarray  # [R_s, 3]
    feat: np.ndarray | None  # [R_s, F]
    path: Path | None = None  # None: not saved yet
    graphs: StoredGraphs | None = None  # the scenes' graphs (sga.index.graphs)

    def __len__(self) -> int:
        return self.cls.shape[0]
