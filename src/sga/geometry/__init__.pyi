from .association import associate_instances, iou_matrix
from .frames import CameraFrame, frame_graph, load_posed_frames
from .fusion import FusionConfig, Instance, fuse_instances, fused_graph
from .graph_from_points import (
    graph_from_instances,
    graph_from_labelled_points,
    instance_clouds,
    max_extent,
)
from .instance_geometry import (
    OrientedBox,
    clean_instance,
    pca_obb,
    voxel_iou,
)
from .labels import NYU40_NAMES, instance_names, nyu40_name
from .registration import (
    Registration,
    evaluate_registration,
    register,
    register_with_instances,
)
from .scannet import Scan, load_scan

__all__ = [
    "CameraFrame",
    "FusionConfig",
    "Instance",
    "NYU40_NAMES",
    "OrientedBox",
    "Registration",
    "Scan",
    "associate_instances",
    "clean_instance",
    "evaluate_registration",
    "frame_graph",
    "fuse_instances",
    "fused_graph",
    "graph_from_instances",
    "graph_from_labelled_points",
    "instance_clouds",
    "instance_names",
    "iou_matrix",
    "load_posed_frames",
    "load_scan",
    "max_extent",
    "nyu40_name",
    "pca_obb",
    "register",
    "register_with_instances",
    "voxel_iou",
]
