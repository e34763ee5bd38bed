"""Batches from shards: the cache's own collate. B: batch, T: nodes, E: edges.

:meth:`PairCache.batch` gathers the pairs' rows from the memory-mapped arrays
with numpy fancy indexing and concatenates them column by column, with no
per-pair Python object. The result is a PyG ``Batch`` of
:class:`~sga.data.pair.GraphPair` with the fields, values and order of
``Batch.from_data_list(pairs, follow_batch=FOLLOW_BATCH)``
(``tests/data/test_cache.py`` checks it), but without PyG's per-pair slice
tables: split it with :meth:`PairCache.get` or
:func:`sga.data.graph.side_graphs`, not ``to_data_list()``, and count its pairs
with :func:`sga.data.pair.pair_count`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch_geometric.data import Batch

from sga.data.cache.arrays import MAPPED_ARRAYS, _ranges, ensure_open_files
from sga.data.cache.shard import Shard
from sga.data.errors import DataError
from sga.data.pair import GraphPair


class PairCache:
    """The pairs of several shards, addressed by one global index.

    Args:
        shard_dirs: converted shard folders (see :func:`build_cache`).
    """

    def __init__(self, shard_dirs: Sequence[Path]) -> None:
        if shard_dirs:
            where = str(Path(shard_dirs[0]).parent)
            ensure_open_files(len(shard_dirs) * len(MAPPED_ARRAYS), where)
        self.shards = [Shard(Path(p)) for p in shard_dirs]
        sizes = np.asarray([len(s) for s in self.shards], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(sizes)])
        dims = {(s.info["vl_dim"], s.info["text_dim"]) for s in self.shards if len(s)}
        if len(dims) > 1:
            raise DataError(
                f"shards have different feature dimensions {dims}",
                path=str(self.shards[0].path.parent),
            )
        self.vl_dim, self.text_dim = dims.pop() if dims else (0, 0)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global pair indices -> (shard id, local index)."""
        sid = np.searchsorted(self.offsets, index, side="right") - 1
        return sid, index - self.offsets[sid]

    def get(self, i: int) -> GraphPair:
        """One pair as a :class:`GraphPair` (the fields of a one-pair batch)."""
        one = self.batch([i])
        pair = GraphPair()
        for key, value in one.to_dict().items():
            if key.endswith(("_batch", "_ptr")):
                continue  # added by the collate
            pair[key] = value[0] if isinstance(value, list) else value
        return pair

    def batch(self, index: Sequence[int] | np.ndarray) -> Batch:
        """Collate pairs `index` straight from the arrays into a GraphPair batch.

        Equivalent to ``collate([self.get(i) for i in index])`` but without
        building per-pair objects.
        """
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= len(self)):
            raise IndexError(f"pair index out of range 0..{len(self) - 1}")
        sid, local = self.locate(index)
        parts: dict[str, list[np.ndarray]] = {}
        meta: dict[str, list] = {
            "task": [],
            "group": [],
            "frame_id": [],
            "scene0": [],
            "scene1": [],
        }
        # keep the requested order: process runs of equal shard id in sequence
        run_starts = np.flatnonzero(np.diff(sid, prepend=-1) != 0)
        run_ends = np.append(run_starts[1:], sid.size)
        for a, b in zip(run_starts, run_ends):
            shard = self.shards[int(sid[a])]
            loc = local[a:b]
            for side, g in (("0", shard.g0[loc]), ("1", shard.g1[loc])):
                starts, counts = (
                    shard.graph_ptr[g],
                    shard.graph_ptr[g + 1] - shard.graph_ptr[g],
                )
                rows = _ranges(starts, counts)
                for name in ("pos", "vl", "size"):
                    parts.setdefault(name + side, []).append(shard.nodes[name][rows])
                parts.setdefault("text" + side, []).append(
                    shard.text_table[shard.nodes["text_index"][rows]]
                )
                parts.setdefault("count" + side, []).append(counts)
                es, ec = shard.edge_ptr[g], shard.edge_ptr[g + 1] - shard.edge_ptr[g]
                parts.setdefault("edges" + side, []).append(
                    shard.edges[:, _ranges(es, ec)].astype(np.int64)
                )
                parts.setdefault("ecount" + side, []).append(ec)
            ms, mc = (
                shard.match_ptr[loc],
                shard.match_ptr[loc + 1] - shard.match_ptr[loc],
            )
            parts.setdefault("matches0", []).append(shard.matches[_ranges(ms, mc)])
            parts.setdefault("overlap", []).append(shard.overlap[loc])
            info = shard.info
            meta["task"] += [info["task"]] * len(loc)
            meta["group"] += [info["group"]] * len(loc)
            for key in ("frame_id", "scene0", "scene1"):
                vals = info[key]
                meta[key] += [vals[j] for j in loc.tolist()]
        return _assemble(parts, meta, len(index), self.vl_dim, self.text_dim)


def _cat(
    parts: dict[str, list[np.ndarray]],
    key: str,
    empty: tuple[int, ...],
    dtype: np.dtype = np.float32,
) -> np.ndarray:
    xs = parts.get(key)
    if not xs:
        return np.zeros(empty, dtype=dtype)
    return np.concatenate(xs, axis=-1 if key.startswith("edges") else 0)


def _assemble(
    parts: dict[str, list[np.ndarray]],
    meta: dict[str, list],
    b: int,
    vl_dim: int,
    text_dim: int,
) -> Batch:
    """The batch of :meth:`PairCache.batch` from its concatenated parts."""
    out = Batch(_base_cls=GraphPair)  # what Batch.from_data_list makes of pairs
    for side in "01":
        counts = torch.from_numpy(_cat(parts, "count" + side, (0,), np.int64))
        ptr = torch.zeros(b + 1, dtype=torch.long)
        ptr[1:] = torch.cumsum(counts, 0)
        for name, d in (("pos", 3), ("vl", vl_dim), ("text", text_dim), ("size", 3)):
            x = _cat(parts, name + side, (0, d))
            # torch widens float16 about 10x faster than numpy's astype here
            out[name + side] = torch.from_numpy(np.ascontiguousarray(x)).float()
        ecounts = torch.from_numpy(_cat(parts, "ecount" + side, (0,), np.int64))
        edges = torch.from_numpy(_cat(parts, "edges" + side, (2, 0), np.int64))
        node_off = ptr[:-1].repeat_interleave(ecounts)
        out["edge_index" + side] = edges + node_off
        out[f"pos{side}_batch"] = torch.arange(b).repeat_interleave(counts)
        out[f"pos{side}_ptr"] = ptr
    out.matches0 = torch.from_numpy(_cat(parts, "matches0", (0,), np.int64)).long()
    out.overlap_ratio = torch.from_numpy(_cat(parts, "overlap", (0,)))
    for key, vals in meta.items():
        out[key] = vals
    return out
