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
"""

from sga.data.durable import atomic_write
from sga.data.io.clouds import CLOUD_SUFFIXES, read_cloud
from sga.data.io.json_files import json_safe, read_json, write_json
from sga.data.io.labelspace import (
    DEFAULT_LAYERS,
    LAYERS,
    VOCABULARIES,
    LabelSpace,
    label_text,
    layer_ids,
    read_labelspace,
)
from sga.data.io.mp3d_house import read_house
from sga.data.io.nx_graphs import from_networkx, to_networkx
from sga.data.io.scannet_sg import (
    PAIR_KEYS,
    PICKLE_NAME,
    SPLITS,
    check_sample,
    load_scannet_sg_pickle,
    pickle_name,
    read_meta_data,
    released_side,
)
from sga.data.io.scene_graphs import read_scene_graph, write_scene_graph
from sga.data.io.spark_dsg import dsg_json_graph, from_spark_dsg, to_spark_dsg
from sga.data.io.spark_files import SPARK_SUFFIXES, check_spark_file
from sga.data.io.topology_map import (
    read_topology_map,
    topology_map_of,
    write_topology_map,
)

__all__ = [
    "CLOUD_SUFFIXES",
    "DEFAULT_LAYERS",
    "LAYERS",
    "LabelSpace",
    "VOCABULARIES",
    "PAIR_KEYS",
    "PICKLE_NAME",
    "SPARK_SUFFIXES",
    "SPLITS",
    "atomic_write",
    "check_sample",
    "check_spark_file",
    "dsg_json_graph",
    "from_networkx",
    "from_spark_dsg",
    "json_safe",
    "label_text",
    "layer_ids",
    "load_scannet_sg_pickle",
    "pickle_name",
    "read_cloud",
    "read_house",
    "read_labelspace",
    "read_json",
    "read_meta_data",
    "read_scene_graph",
    "read_topology_map",
    "released_side",
    "to_networkx",
    "to_spark_dsg",
    "topology_map_of",
    "write_json",
    "write_scene_graph",
    "write_topology_map",
]
