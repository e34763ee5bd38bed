"""One shard, opened: its arrays memory-mapped and checked (SECURITY.md).
G: unique graphs, T: nodes, E: edges.
"""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np

from sga.data.cache.arrays import (
    MAPPED_ARRAYS,
    NODE_ARRAYS,
)
from sga.data.durable import (
    recover_for_reading,
)
from sga.data.errors import DataError
from sga.data.io import (
    read_json,
)
from sga.data.safe_files import read_npy


class Shard:
    """One converted pickle, memory-mapped.

    The arrays are checked when the shard is opened (:meth:`_check`): a cache
    folder is a file format like any other (SECURITY.md), and a crafted or
    damaged shard must fail here with a DataError naming the file, not with an
    IndexError or NaN in the middle of an epoch.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        recover_for_reading(path)  # a replacement that a kill interrupted
        self.info = self._info(path / "info.json")
        self.nodes = {a: self._load(a) for a in NODE_ARRAYS}
        self.text_table = self._load("text_table")
        self.graph_ptr = self._load("graph_ptr")
        self.edge_ptr = self._load("edge_ptr")
        self.edges = self._load("edges")
        self.g0 = self._load("g0")
        self.g1 = self._load("g1")
        self.matches = self._load("matches")
        self.overlap = self._load("overlap")
        self._check()
        n0 = self.graph_ptr[self.g0 + 1] - self.graph_ptr[self.g0]
        self.match_ptr = np.concatenate([[0], np.cumsum(n0)])

    @staticmethod
    def _info(path: Path) -> dict:
        info = read_json(path, root=path.parent)
        if not isinstance(info, dict):
            raise DataError("expected a JSON object", path=path)
        for key in ("pairs", "graphs", "vl_dim", "text_dim"):
            v = info.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DataError("must be a count", path=path, field=key)
        for key in ("task", "group"):
            if not isinstance(info.get(key), str):
                raise DataError("must be a string", path=path, field=key)
        for key in ("frame_id", "scene0", "scene1"):
            v = info.get(key)
            if (
                not isinstance(v, list)
                or len(v) != info["pairs"]
                or not all(isinstance(x, str) for x in v)
            ):
                raise DataError(
                    f"must be a list of {info['pairs']} strings", path=path, field=key
                )
        return info

    def _load(self, name: str) -> np.ndarray:
        """`name`.npy, memory-mapped if it is one of :data:`MAPPED_ARRAYS`."""
        path = self.path / f"{name}.npy"
        try:  # a regular file inside the shard, its header checked first
            return read_npy(path, mmap=name in MAPPED_ARRAYS, root=self.path)
        except OSError as e:
            if e.errno == errno.EMFILE:
                msg = (  # not the file's fault: say what is
                    f"too many open files (each open shard keeps "
                    f"{len(MAPPED_ARRAYS)}): raise `ulimit -n`"
                )
            else:
                msg = f"not a readable array ({type(e).__name__}: {str(e)[:200]})"
            raise DataError(msg, path=path) from None

    def _fail(self, name: str, msg: str) -> None:
        raise DataError(msg, path=self.path / f"{name}.npy")

    def _check(self) -> None:
        """Dtypes, shapes, pointers and indices agree; features are finite."""
        info = self.info
        n_pairs, n_graphs = info["pairs"], info["graphs"]
        rows = self.nodes["pos"].shape[0] if self.nodes["pos"].ndim else -1
        t = self.text_table
        shape = {
            "pos": (rows, 3),
            "size": (rows, 3),
            "vl": (rows, info["vl_dim"]),
            "text_table": (t.shape[0] if t.ndim else -1, info["text_dim"]),
        }
        for name, a in (*self.nodes.items(), ("text_table", t)):
            if name == "text_index":
                continue
            if a.dtype.kind != "f" or a.shape != shape[name]:
                self._fail(
                    name,
                    f"{a.dtype} {list(a.shape)}, expected float {list(shape[name])}",
                )
            if not np.isfinite(a).all():
                self._fail(name, "contains NaN or Inf")
        ti = self.nodes["text_index"]
        if ti.dtype.kind not in "iu" or ti.shape != (rows,):
            self._fail("text_index", f"{ti.dtype} {list(ti.shape)}, expected [{rows}]")
        if ti.size and (ti.min() < 0 or ti.max() >= t.shape[0]):
            self._fail("text_index", f"row outside the text table 0..{t.shape[0] - 1}")
        for name, ptr, end in (
            ("graph_ptr", self.graph_ptr, rows),
            (
                "edge_ptr",
                self.edge_ptr,
                self.edges.shape[-1] if self.edges.ndim else -1,
            ),
        ):
            if ptr.dtype.kind not in "iu" or ptr.shape != (n_graphs + 1,):
                self._fail(
                    name,
                    f"{ptr.dtype} {list(ptr.shape)}, expected "
                    f"integers [{n_graphs + 1}]",
                )
            # bounds first: np.diff of unbounded integers can wrap around
            p = ptr.astype(np.int64, casting="unsafe")
            if (
                p[0] != 0
                or p[-1] != end
                or (p < 0).any()
                or (p > end).any()
                or (np.diff(p) < 0).any()
            ):
                self._fail(name, f"must rise from 0 to {end}")
            setattr(self, name, p)  # int64 from here on, whatever it was stored as
        e = self.edges
        if e.dtype.kind not in "iu" or e.ndim != 2 or e.shape[0] != 2:
            self._fail("edges", f"{e.dtype} {list(e.shape)}, expected integers [2, E]")
        sizes = np.diff(self.graph_ptr)
        per_edge = np.repeat(sizes, np.diff(self.edge_ptr))  # nodes of its graph
        if e.size and ((e < 0).any() or (e >= per_edge[None]).any()):
            self._fail("edges", "an edge points outside its graph")
        for name, g in (("g0", self.g0), ("g1", self.g1)):
            if g.dtype.kind not in "iu" or g.shape != (n_pairs,):
                self._fail(name, f"{g.dtype} {list(g.shape)}, expected [{n_pairs}]")
            if g.size and (g.min() < 0 or g.max() >= n_graphs):
                self._fail(name, f"graph index outside 0..{n_graphs - 1}")
        m = self.matches
        n0 = sizes[self.g0] if n_pairs else np.zeros(0, dtype=np.int64)
        if m.dtype.kind not in "iu" or m.shape != (int(n0.sum()),):
            self._fail(
                "matches",
                f"{m.dtype} {list(m.shape)}, expected integers [{int(n0.sum())}]",
            )
        n1 = np.repeat(sizes[self.g1], n0) if n_pairs else n0
        if m.size and ((m < -1).any() or (m >= n1).any()):
            self._fail("matches", "a match points outside graph 1")
        if self.overlap.dtype.kind != "f" or self.overlap.shape != (n_pairs,):
            self._fail("overlap", f"expected floats [{n_pairs}]")

    def __len__(self) -> int:
        return int(self.g0.shape[0])
