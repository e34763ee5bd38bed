"""File formats, read strictly and written crash-safely (SECURITY.md).

N: nodes, E: edges, P: points.

- :mod:`~sga.data.io.json_files`: bounded JSON reads, strict atomic writes, the
  field checks of every JSON format;
- :mod:`~sga.data.io.topology_map`: ScanNet-SG ``topology_map.json`` (sga's own
  scene-graph file);
- :mod:`~sga.data.io.scannet_sg`: the released ScanNet-SG layout (split folders,
  pair pickles, ``meta_data.json``);
- :mod:`~sga.data.io.spark_dsg`: Spark-DSG / Hydra graphs (with spark-dsg, or
  their JSON without it);
- :mod:`~sga.data.io.labelspace`: the names of a mapper's integer labels;
- :mod:`~sga.data.io.mp3d_house`: Matterport3D ``.house`` annotations;
- :mod:`~sga.data.io.nx_graphs`: networkx graphs;
- :mod:`~sga.data.io.scene_graphs`: any scene-graph file by its suffix;
- :mod:`~sga.data.io.clouds`: a user's point cloud (``.npy``, ``.ply``, ``.pcd``).

The crash-safe replace and locks are :mod:`sga.data.durable`, the bounded
readers under all of them :mod:`sga.data.safe_files` and
:mod:`sga.data.safe_pickle`.

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
