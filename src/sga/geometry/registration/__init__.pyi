from .features import RANSAC_MAX_ITERATION, VOXEL, Registration
from .global_registration import (
    KISS_VOXEL_FACTOR,
    METHODS,
    register,
)
from .instances import (
    GLOBAL_SOURCE,
    GT_SOURCE,
    INSTANCE_METHODS,
    METHOD_LABELS,
    register_with_instances,
)
from .refine import (
    GICP_DISTANCE_FACTOR,
    ICP_BACKENDS,
    evaluate_registration,
    refine_icp,
)

__all__ = [
    "GICP_DISTANCE_FACTOR",
    "GLOBAL_SOURCE",
    "GT_SOURCE",
    "ICP_BACKENDS",
    "INSTANCE_METHODS",
    "KISS_VOXEL_FACTOR",
    "METHODS",
    "METHOD_LABELS",
    "RANSAC_MAX_ITERATION",
    "Registration",
    "VOXEL",
    "evaluate_registration",
    "refine_icp",
    "register",
    "register_with_instances",
]
