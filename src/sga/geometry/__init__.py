"""Geometry: point clouds, PCA boxes, scan and frame graphs, fusion, registration."""

from sga.geometry.graph import (
    graph_from_instances,
    graph_from_labelled_points,
    instance_clouds,
    max_extent,
)
from sga.geometry.labels import NYU40_NAMES, instance_names, nyu40_name
from sga.geometry.pointcloud import OrientedBox, clean_instance, pca_obb, voxel_iou
from sga.geometry.scannet import Scan, load_scan

__all__ = [
    "NYU40_NAMES",
    "OrientedBox",
    "Scan",
    "clean_instance",
    "graph_from_instances",
    "graph_from_labelled_points",
    "instance_clouds",
    "instance_names",
    "load_scan",
    "max_extent",
    "nyu40_name",
    "pca_obb",
    "voxel_iou",
]
