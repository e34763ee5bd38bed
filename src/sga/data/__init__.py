"""Scene graph data: model, file formats, synthetic ScanNet-SG, pairs and batches."""

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph, knn_edges

__all__ = ["DataError", "SceneGraph", "knn_edges"]
