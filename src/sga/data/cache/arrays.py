"""What a shard holds: the cache version, its arrays, a source file, and the
open-file budget that memory-mapping many shards needs.
T: nodes of all unique graphs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sga.data.errors import DataError

CACHE_VERSION = 2  # 2: text features as a per-shard table + per-node index


FEATURE_DTYPE = np.float16  # vl / text features: halves the cache, ample precision


NODE_ARRAYS = ("pos", "vl", "size", "text_index")


# the other arrays of a shard besides its edges (edges.npy, edge_ptr.npy)
PAIR_ARRAYS = ("text_table", "graph_ptr", "g0", "g1", "matches", "overlap")


# the VL features, the bulk of a shard's bytes, stay memory-mapped (one open file
# while the shard is open); every other array is read into memory
MAPPED_ARRAYS = ("vl",)


OPEN_FILES_RESERVE = 256  # open files left to everything else when raising the limit


def _open_files() -> int:
    """Files this process has open now (0 where the OS does not list them)."""
    for d in ("/proc/self/fd", "/dev/fd"):
        try:
            return len(os.listdir(d))
        except OSError:
            continue
    return 0


def ensure_open_files(n: int, where: str) -> None:
    """Make room for `n` more open files: raise the soft RLIMIT_NOFILE (up to the
    hard limit) when needed. A shard keeps one open file per memory-mapped array
    (:data:`MAPPED_ARRAYS`), and the default synthetic set has 700 shards, more
    than the common soft limit of 1024 allows for training plus validation.

    Raises:
        DataError: naming `where` when even the hard limit is too low.
    """
    try:
        import resource
    except ImportError:  # no rlimits (Windows): nothing to raise
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = _open_files() + n + OPEN_FILES_RESERVE
    if soft == resource.RLIM_INFINITY or need <= soft:
        return
    if hard != resource.RLIM_INFINITY and need > hard:
        raise DataError(
            f"opening these shards needs about {need} open files and the hard "
            f"limit is {hard}: raise it (`ulimit -Hn`, as root) or open fewer "
            "groups at once",
            path=where,
        )
    resource.setrlimit(resource.RLIMIT_NOFILE, (need, hard))


@dataclass(frozen=True)
class SourceFile:
    """One released pickle and what its pairs are."""

    path: Path
    task: str  # f2s | s2s
    group: str  # self | cross | open_vocab | subscan


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenate `arange(s, s + c)` for every (s, c), vectorised."""
    if counts.size == 1:  # a run of one pair: most runs of a shuffled batch
        s = int(starts[0])
        return np.arange(s, s + int(counts[0]))
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(counts) - counts
    return np.repeat(starts - offsets, counts) + np.arange(total)
