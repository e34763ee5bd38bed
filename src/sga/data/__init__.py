"""Scene graph data: model, file formats, synthetic ScanNet-SG, pairs and batches.

The public names below are imported lazily, on first use: ``import sga.data``
(and so ``import sga.models``) loads neither Lightning nor PyG until a name that
needs them (``ScanNetSGDataModule``, ``GraphPair``) is used.
"""

from __future__ import annotations

import importlib
from typing import Any

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph, knn_edges

#: public name -> module that defines it
_LAZY = {
    "ScanNetSGDataModule": "sga.data.datamodule",
    "GraphPair": "sga.data.pair",
    "collate": "sga.data.pair",
    "dense_batch": "sga.data.pair",
    "read_topology_map": "sga.data.io",
    "write_topology_map": "sga.data.io",
    "load_scannet_sg_pickle": "sga.data.io",
    "read_meta_data": "sga.data.io",
    "read_scene_graph": "sga.data.io",
    "to_graph_pair": "sga.data.pair",
    "load_plain_pickle": "sga.data.safe_pickle",
    "embed_texts": "sga.data.text",
}

__all__ = ["DataError", "SceneGraph", "knn_edges", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'sga.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
