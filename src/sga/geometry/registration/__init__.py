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

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
