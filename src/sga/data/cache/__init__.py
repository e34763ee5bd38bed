"""Native pair cache: released pickles converted once into memory-mapped shards.

P: pairs, G: unique graphs, T: nodes of all unique graphs, E: edges, B: batch.

One shard per source pickle (`<cache>/<shard>/`): the unique graphs of that file
(a scan graph shared by thousands of frame pairs is stored once), their kNN edges,
and the pairs as graph ids + ground truth. Text features are stored once per
distinct vector (`text_table`, in practice one row per label) and indexed per
node (`text_index`). Each shard is written by the crash-safe folder replace of
:mod:`sga.data.durable` (completion marker last), and a converter holds the
cache folder's writer lock: an interrupted conversion resumes where it stopped,
a concurrent one waits and then reuses, and a half-written shard is never used.
Loading a batch is numpy fancy indexing on memory-mapped arrays, with no
per-pair Python objects. The synthetic generator writes shards directly
(:func:`write_shard`, its ``layout="compact"``), without pickles.

The package: :mod:`~.arrays` (arrays, version, open-file budget),
:mod:`~.write` (pickles and pairs into shards), :mod:`~.shard` (one shard,
opened and checked), :mod:`~.batches` (:class:`PairCache` and its collate),
:mod:`~.folders` (a cache folder built under its lock), :mod:`~.compact` (the
compact dataset layout's ``shards/index.json``).
"""

from sga.data.cache.arrays import (
    CACHE_VERSION,
    FEATURE_DTYPE,
    MAPPED_ARRAYS,
    NODE_ARRAYS,
    OPEN_FILES_RESERVE,
    PAIR_ARRAYS,
    SourceFile,
    ensure_open_files,
)
from sga.data.cache.batches import PairCache
from sga.data.cache.compact import (
    COMPACT_FORMAT,
    COMPACT_INDEX,
    SHARD_KINDS,
    is_compact,
    read_compact_index,
    write_compact_index,
)
from sga.data.cache.folders import build_cache, reedge_cache
from sga.data.cache.shard import Shard
from sga.data.cache.write import convert_file, reedge_shard, write_shard

__all__ = [
    "CACHE_VERSION",
    "COMPACT_FORMAT",
    "COMPACT_INDEX",
    "FEATURE_DTYPE",
    "MAPPED_ARRAYS",
    "NODE_ARRAYS",
    "OPEN_FILES_RESERVE",
    "PAIR_ARRAYS",
    "SHARD_KINDS",
    "PairCache",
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
