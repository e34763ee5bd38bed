from .arrays import (
    CACHE_VERSION,
    FEATURE_DTYPE,
    MAPPED_ARRAYS,
    NODE_ARRAYS,
    OPEN_FILES_RESERVE,
    PAIR_ARRAYS,
    SourceFile,
    ensure_open_files,
)
from .batches import PairCache
from .compact import (
    COMPACT_FORMAT,
    COMPACT_INDEX,
    SHARD_KINDS,
    is_compact,
    read_compact_index,
    write_compact_index,
)
from .folders import build_cache, reedge_cache
from .shard import Shard
from .write import convert_file, reedge_shard, write_shard

__all__ = [
    "CACHE_VERSION",
    "COMPACT_FORMAT",
    "COMPACT_INDEX",
    "FEATURE_DTYPE",
    "MAPPED_ARRAYS",
    "NODE_ARRAYS",
    "OPEN_FILES_RESERVE",
    "PAIR_ARRAYS",
    "PairCache",
    "SHARD_KINDS",
    "Shard",
    "SourceFile",
    "build_cache",
    "convert_file",
    "ensure_open_files",
    "is_compact",
    "read_compact_index",
    "reedge_cache",
    "reedge_shard",
    "write_compact_index",
    "write_shard",
]
