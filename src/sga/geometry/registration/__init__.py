"""Point-cloud registration (open3d). P: points, C: correspondences.

Global registration by FPFH features + RANSAC (or RANSAC on nearest-neighbour point
correspondences, or KISS-Matcher), refined by point-to-point ICP or GICP, as OpenSGA
uses to align scans of the same scene (Section 5.2, Appendix A), and the
instance-guided variants of the appendix's downstream registration. All transforms
map source points onto the target: `x_target = T @ x_source`.

- :mod:`.features`: downsampling, FPFH, mutual matches, RANSAC; :class:`Registration`;
- :mod:`.global_registration`: :func:`register` (no correspondences);
- :mod:`.refine`: :func:`refine_icp`, :func:`evaluate_registration` (fitness, RMSE);
- :mod:`.instances`: :func:`register_with_instances` (`one2one_fpfh`,
  `cropped_fpfh`).

The error metrics (RRE, RTE, registration recall) are :mod:`sga.metrics.registration`.
"""

from sga.geometry.registration.features import RANSAC_MAX_ITERATION, VOXEL, Registration
from sga.geometry.registration.global_registration import (
    KISS_VOXEL_FACTOR,
    METHODS,
    register,
)
from sga.geometry.registration.instances import (
    GLOBAL_SOURCE,
    GT_SOURCE,
    INSTANCE_METHODS,
    METHOD_LABELS,
    register_with_instances,
)
from sga.geometry.registration.refine import (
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
    "VOXEL",
    "Registration",
    "evaluate_registration",
    "refine_icp",
    "register",
    "register_with_instances",
]
