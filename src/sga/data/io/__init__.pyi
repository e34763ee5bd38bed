from .clouds import CLOUD_SUFFIXES, read_cloud
from .frame_streams import Frame, frames_of_folder, frames_of_lines
from .json_files import json_safe, read_json, write_json
from .labelspace import (
    DEFAULT_LAYERS,
    LAYERS,
    VOCABULARIES,
    LabelSpace,
    label_text,
    layer_ids,
    read_labelspace,
)
from .mp3d_house import read_house
from .nx_graphs import from_networkx, to_networkx
from .scannet_sg import (
    PAIR_KEYS,
    PICKLE_NAME,
    SPLITS,
    check_sample,
    load_scannet_sg_pickle,
    pickle_name,
    read_meta_data,
    released_side,
)
from .scene_graphs import read_scene_graph, write_scene_graph
from .spark_dsg import dsg_json_graph, from_spark_dsg, to_spark_dsg
from .spark_files import SPARK_SUFFIXES, check_spark_file
from .topology_map import (
    read_topology_map,
    topology_map_doc,
    topology_map_of,
    write_topology_map,
)

__all__ = [
    "Frame",
    "frames_of_folder",
    "frames_of_lines",
    "CLOUD_SUFFIXES",
    "DEFAULT_LAYERS",
    "LAYERS",
    "LabelSpace",
    "PAIR_KEYS",
    "PICKLE_NAME",
    "SPARK_SUFFIXES",
    "SPLITS",
    "VOCABULARIES",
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
    "read_json",
    "read_labelspace",
    "read_meta_data",
    "read_scene_graph",
    "read_topology_map",
    "released_side",
    "to_networkx",
    "to_spark_dsg",
    "topology_map_doc",
    "topology_map_of",
    "write_json",
    "write_scene_graph",
    "write_topology_map",
]
