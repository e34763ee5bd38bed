"""Geometry: point clouds, PCA boxes, scan and frame graphs, fusion, registration."""

from sga.geometry.association import associate_instances, iou_matrix
from sga.geometry.frames import CameraFrame, frame_graph, load_posed_frames
from sga.geometry.fusion import FusionConfig, Instance, fuse_instances, fused_graph
from sga.geometry.graph_from_points import (
    graph_from_instances,
    graph_from_labelled_points,
    instance_clouds,
    max_extent,
)
from sga.geometry.instance_geometry import (
    OrientedBox,
    clean_instance,
    pca_obb,
    voxel_iou,
)
from sga.geometry.labels import NYU40_NAMES, instance_names, nyu40_name
from sga.geometry.registration import (
    Registration,
    evaluate_registration,
    register,
    register_with_instances,
)
from sga.geometry.scannet import Scan, load_scan
from sga.metrics.registration import registration_metrics, rre_deg, rte_m

__all__ = [
    "CameraFrame",
    "FusionConfig",
    "Instance",
    "frame_graph",
    "fuse_instances",
    "fused_graph",
    "load_posed_frames",
    "Registration",
    "associate_instances",
    "evaluate_registration",
    "iou_matrix",
    "register",
    "register_with_instances",
    "registration_metrics",
    "rre_deg",
    "rte_m",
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
