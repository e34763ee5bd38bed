from .datamodule import ScanNetSGDataModule
from .errors import DataError
from .io import (
    load_scannet_sg_pickle,
    read_meta_data,
    read_scene_graph,
    read_topology_map,
    write_topology_map,
)
from .pair import GraphPair, collate, dense_batch, to_graph_pair
from .safe_pickle import load_plain_pickle
from .scene_graph import SceneGraph, knn_edges
from .text import embed_texts

__all__ = [
    "DataError",
    "GraphPair",
    "ScanNetSGDataModule",
    "SceneGraph",
    "collate",
    "dense_batch",
    "embed_texts",
    "knn_edges",
    "load_plain_pickle",
    "load_scannet_sg_pickle",
    "read_meta_data",
    "read_scene_graph",
    "read_topology_map",
    "to_graph_pair",
    "write_topology_map",
]
