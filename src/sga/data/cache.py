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
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import stat
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch_geometric.data import Batch

from sga.data.durable import (
    atomic_write,
    is_complete,
    recover_for_reading,
    replace_folder,
    tidy_folder,
    writer_lock,
)
from sga.data.errors import DataError
from sga.data.io import (
    PAIR_KEYS,
    SPLITS,
    check_sample,
    load_scannet_sg_pickle,
    read_json,
)
from sga.data.pair import GraphPair
from sga.data.safe_files import inside, read_npy
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, knn_edges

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


def _shard_name(src: SourceFile, params: dict) -> str:
    st = src.path.stat()
    key = json.dumps(
        [
            str(src.path.resolve()),
            st.st_size,
            int(st.st_mtime),
            src.task,
            src.group,
            params,
            CACHE_VERSION,
        ]
    )
    return f"{src.path.stem}-{hashlib.sha1(key.encode()).hexdigest()[:12]}"


def convert_file(
    src: SourceFile,
    shard_dir: Path,
    scale: float,
    k: int,
    max_dist: float | None,
    lock: bool = True,
) -> None:
    """Convert one released pickle into a shard folder (crash-safely; `lock`:
    as :func:`write_shard`)."""
    samples = load_scannet_sg_pickle(src.path)
    write_shard(
        samples, shard_dir, scale, k, max_dist, src.task, src.group, src.path, lock
    )


def write_shard(
    samples: Sequence[dict],
    shard_dir: Path,
    scale: float,
    k: int,
    max_dist: float | None,
    task: str,
    group: str,
    source: str | os.PathLike,
    lock: bool = True,
    private: bool = False,
) -> None:
    """Write released-layout pair dicts as one shard folder, crash-safely
    (:func:`~sga.data.durable.replace_folder`).

    Args:
        samples: pair dicts in the released layout (as a pair pickle holds them);
            each is validated like a file's (:func:`~sga.data.io.check_sample`).
        shard_dir: the shard folder to create (replaced if it exists).
        scale: metres per unit of the samples' positions and boxes.
        k, max_dist: the kNN edges stored with every graph.
        task, group: what the pairs are (``f2s``/``s2s``; self, cross, ...).
        source: where the samples come from; errors name it.
        lock: hold the shard folder's writer lock (False: the caller holds one
            that covers it).
        private: `shard_dir` lies in a temporary folder that its writer replaces
            as a whole (the synthetic generator's): write the files directly.
    """
    graphs: dict[bytes, int] = {}
    # graphs that are the same objects as an earlier pair's (a generator's or a
    # pickle's shared scan graph) skip the hash; `samples` keeps them alive, so
    # their ids are not reused while this runs
    same_objects: dict[tuple[int, ...], int] = {}
    nodes: dict[str, list[np.ndarray]] = {a: [] for a in ("pos", "vl", "size")}
    text_rows: list[np.ndarray] = []
    graph_n: list[int] = []
    edges: list[np.ndarray] = []
    g0, g1, matches, overlap = [], [], [], []
    strings: dict[str, list[str]] = {"frame_id": [], "scene0": [], "scene1": []}
    dims: set[tuple[int, int]] = set()

    def add_graph(s: dict, arr: dict[str, np.ndarray], side: str, i: int) -> int:
        ident = tuple(id(s.get(f"{key}{side}")) for key in PAIR_KEYS)
        if ident in same_objects:
            return same_objects[ident]
        pos = arr[f"keypoints{side}"].astype(np.float64) * scale
        with np.errstate(over="ignore"):  # checked just below
            feats = (
                pos.astype(np.float32),
                arr[f"descriptors{side}"],
                arr[f"text_embedding{side}"],
                (arr[f"bbox{side}"].astype(np.float64) * scale).astype(np.float32),
            )
        for f, name in ((feats[0], "keypoints"), (feats[3], "bbox")):
            if not np.isfinite(f).all():
                raise DataError(
                    f"times the scene scale {scale:g} leaves the float32 range",
                    path=source,
                    sample=i,
                    field=f"{name}{side}",
                )
        h = hashlib.sha1()
        for f in feats:
            h.update(np.ascontiguousarray(f).tobytes())
        key = h.digest()
        if key not in graphs:
            graphs[key] = len(graph_n)
            nodes["pos"].append(feats[0])
            nodes["vl"].append(feats[1].astype(FEATURE_DTYPE))
            text_rows.append(feats[2].astype(FEATURE_DTYPE))
            nodes["size"].append(feats[3])
            graph_n.append(pos.shape[0])
            edges.append(_graph_edges(pos, k, max_dist))
        same_objects[ident] = graphs[key]
        return graphs[key]

    for i, s in enumerate(samples):
        arr = check_sample(s, source, i)
        dims.add((arr["descriptors0"].shape[1], arr["text_embedding0"].shape[1]))
        if len(dims) > 1:
            raise DataError(
                f"feature dimensions differ between samples: {dims}",
                path=source,
                sample=i,
                field="descriptors0",
            )
        g0.append(add_graph(s, arr, "0", i))
        g1.append(add_graph(s, arr, "1", i))
        matches.append(arr["matches0"])
        overlap.append(float(s.get("overlap_ratio", float("nan"))))
        strings["frame_id"].append(str(s.get("frame_id", s.get("subscan_id0", ""))))
        strings["scene0"].append(str(s.get("frame_scene", "")))
        strings["scene1"].append(str(s.get("scene_graph_id", s.get("subscan_id1", ""))))

    vl_dim, text_dim = dims.pop() if dims else (0, 0)
    with _private(shard_dir) if private else replace_folder(shard_dir, lock) as tmp:
        empty = {"pos": (0, 3), "vl": (0, vl_dim), "size": (0, 3)}
        for a, rows in nodes.items():
            data = (
                np.concatenate(rows) if rows else np.zeros(empty[a], dtype=np.float32)
            )
            np.save(tmp / f"{a}.npy", data)
        text = (
            np.concatenate(text_rows)
            if text_rows
            else np.zeros((0, text_dim), FEATURE_DTYPE)
        )
        table, index = _row_table(text)
        np.save(tmp / "text_table.npy", table)
        np.save(tmp / "text_index.npy", index)
        gn = np.asarray(graph_n, dtype=np.int64)
        np.save(tmp / "graph_ptr.npy", np.concatenate([[0], np.cumsum(gn)]))
        _save_edges(tmp, edges)
        np.save(tmp / "g0.npy", np.asarray(g0, dtype=np.int64))
        np.save(tmp / "g1.npy", np.asarray(g1, dtype=np.int64))
        m = np.concatenate(matches) if matches else np.zeros(0, dtype=np.int64)
        np.save(tmp / "matches.npy", m)
        np.save(tmp / "overlap.npy", np.asarray(overlap, dtype=np.float32))
        info = {
            "source": str(source),
            "task": task,
            "group": group,
            "pairs": len(g0),
            "graphs": len(graph_n),
            "vl_dim": vl_dim,
            "text_dim": text_dim,
            "k": k,
            "max_dist": max_dist,
            **strings,
        }
        (tmp / "info.json").write_text(json.dumps(info), encoding="utf-8")


@contextlib.contextmanager
def _private(folder: Path) -> Iterator[Path]:
    """`folder`, created, to write into directly (see :func:`write_shard`)."""
    folder.mkdir(parents=True)
    yield folder


def _row_table(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of `x [T, D]` in first-seen order, and each row's index."""
    if x.shape[0] == 0:
        return x, np.zeros(0, dtype=np.int32)
    _, first, inverse = np.unique(
        x.view(np.dtype((np.void, x.dtype.itemsize * x.shape[1]))).reshape(-1),
        return_index=True,
        return_inverse=True,
    )
    order = np.argsort(first)  # unique's order is by bytes: make it first-seen
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return x[first[order]], rank[inverse.reshape(-1)].astype(np.int32)


def _graph_edges(pos: np.ndarray, k: int, max_dist: float | None) -> np.ndarray:
    """kNN edges `[2, E]` int32 of one graph's float64 positions `[N, 3]`."""
    e = knn_edges(torch.from_numpy(pos), k=k, max_dist=max_dist)
    return e.numpy().astype(np.int32)


def _save_edges(folder: Path, edges: list[np.ndarray]) -> None:
    """`edges.npy [2, E]` and `edge_ptr.npy [G + 1]` of per-graph edge lists."""
    en = np.asarray([e.shape[1] for e in edges], dtype=np.int64)
    np.save(folder / "edge_ptr.npy", np.concatenate([[0], np.cumsum(en)]))
    np.save(
        folder / "edges.npy",
        np.concatenate(edges, axis=1) if edges else np.zeros((2, 0), dtype=np.int32),
    )


def reedge_shard(
    src: Path, shard_dir: Path, k: int, max_dist: float | None, lock: bool = True
) -> None:
    """Copy the shard `src` to `shard_dir` with kNN edges `(k, max_dist)`
    (crash-safely; `lock`: as :func:`write_shard`)."""
    shard = Shard(src)  # checked
    with replace_folder(shard_dir, lock=lock) as tmp:
        # only the shard's own arrays, and only regular files (a crafted folder
        # may hold links to devices or to files outside it)
        for name in (*NODE_ARRAYS, *PAIR_ARRAYS):
            f = src / f"{name}.npy"
            if not stat.S_ISREG(f.lstat().st_mode):
                raise DataError("not a regular file", path=f)
            shutil.copyfile(f, tmp / f.name)
        ptr, pos = shard.graph_ptr, shard.nodes["pos"].astype(np.float64)
        edges = [
            _graph_edges(pos[a:b], k, max_dist)
            for a, b in zip(ptr[:-1].tolist(), ptr[1:].tolist())
        ]
        _save_edges(tmp, edges)
        info = {**shard.info, "k": k, "max_dist": max_dist, "source": str(src)}
        (tmp / "info.json").write_text(json.dumps(info), encoding="utf-8")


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
        """One pair as a :class:`GraphPair`."""
        return self.batch([i]).get_example(0)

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
    out = Batch(_base_cls=GraphPair)
    slice_dict: dict[str, torch.Tensor] = {}
    inc_dict: dict[str, torch.Tensor] = {}
    for side in "01":
        counts = torch.from_numpy(_cat(parts, "count" + side, (0,), np.int64))
        ptr = torch.zeros(b + 1, dtype=torch.long)
        ptr[1:] = torch.cumsum(counts, 0)
        for name, d in (("pos", 3), ("vl", vl_dim), ("text", text_dim), ("size", 3)):
            x = _cat(parts, name + side, (0, d))
            # torch widens float16 about 10x faster than numpy's astype here
            out[name + side] = torch.from_numpy(np.ascontiguousarray(x)).float()
            slice_dict[name + side] = ptr
            inc_dict[name + side] = torch.zeros(b, dtype=torch.long)
        ecounts = torch.from_numpy(_cat(parts, "ecount" + side, (0,), np.int64))
        eptr = torch.zeros(b + 1, dtype=torch.long)
        eptr[1:] = torch.cumsum(ecounts, 0)
        edges = torch.from_numpy(_cat(parts, "edges" + side, (2, 0), np.int64))
        node_off = ptr[:-1].repeat_interleave(ecounts)
        out["edge_index" + side] = edges + node_off
        slice_dict["edge_index" + side] = eptr
        inc_dict["edge_index" + side] = ptr[:-1]
        out[f"pos{side}_batch"] = torch.arange(b).repeat_interleave(counts)
        out[f"pos{side}_ptr"] = ptr
    out.matches0 = torch.from_numpy(_cat(parts, "matches0", (0,), np.int64)).long()
    slice_dict["matches0"] = out.pos0_ptr
    inc_dict["matches0"] = torch.zeros(b, dtype=torch.long)
    out.overlap_ratio = torch.from_numpy(_cat(parts, "overlap", (0,)))
    slice_dict["overlap_ratio"] = torch.arange(b + 1)
    inc_dict["overlap_ratio"] = torch.zeros(b, dtype=torch.long)
    for key, vals in meta.items():
        out[key] = vals
        slice_dict[key] = torch.arange(b + 1)
        inc_dict[key] = torch.zeros(b, dtype=torch.long)
    out._num_graphs = b
    out._slice_dict = slice_dict
    out._inc_dict = inc_dict
    return out


def build_cache(
    sources: Sequence[SourceFile],
    cache_dir: str | os.PathLike,
    scale: float,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    progress: bool = True,
) -> list[Path]:
    """Convert `sources` into shards under `cache_dir`; reuse shards already built.

    Returns the shard folders in the order of `sources`. A conversion that was
    interrupted resumes: finished shards are kept, the unfinished one is redone.
    """
    params = {"scale": scale, "k": k, "max_dist": max_dist}
    with _cache_folder(cache_dir) as cache_dir:
        dirs = [cache_dir / _shard_name(src, params) for src in sources]
        _make_missing(
            zip(sources, dirs),
            lambda src, d: convert_file(src, d, scale, k, max_dist, lock=False),
            f"caching {cache_dir.name}",
            "file",
            progress,
        )
        _write_cache_index(cache_dir, params, dirs, sources)
    return dirs


@contextlib.contextmanager
def _cache_folder(cache_dir: str | os.PathLike) -> Iterator[Path]:
    """`cache_dir`, created and held under its writer lock (a second converter
    waits, then reuses), with what a killed conversion left tidied away."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with writer_lock(cache_dir):
        tidy_folder(cache_dir)
        yield cache_dir


def _make_missing(
    jobs: Iterable[tuple[object, Path]],
    make: Callable[[object, Path], None],
    desc: str,
    unit: str,
    progress: bool,
) -> None:
    """`make(source, folder)` for each job whose folder is not complete."""
    todo = [(src, d) for src, d in jobs if not is_complete(d)]
    if todo:
        from tqdm import tqdm

        for src, d in tqdm(
            todo, desc=desc, unit=unit, disable=not progress, leave=False
        ):
            make(src, d)


def _write_cache_index(
    cache_dir: Path, params: dict, dirs: list[Path], sources: Sequence[SourceFile]
) -> None:
    with atomic_write(cache_dir / "index.json", "w") as f:
        json.dump(
            {
                "version": CACHE_VERSION,
                "params": params,
                "shards": [d.name for d in dirs],
                "sources": [str(s.path) for s in sources],
            },
            f,
            indent=1,
        )


# ---------------------------------------------------------------------------
# a dataset stored as shards (the synthetic generator's compact layout)

COMPACT_INDEX = "shards/index.json"  # under a dataset root: its shards, by split
COMPACT_FORMAT = "sga-shards"
SHARD_KINDS = {
    ("f2s", "self"),
    ("f2s", "cross"),
    ("f2s", "open_vocab"),
    ("s2s", "subscan"),
}


def is_compact(root: str | os.PathLike) -> bool:
    """Whether the dataset root `root` stores its pairs as shards."""
    return (Path(root) / COMPACT_INDEX).is_file()


def write_compact_index(
    root: Path, params: dict, shards: Sequence[tuple[str, str, str, str]]
) -> None:
    """Write :data:`COMPACT_INDEX`: `params` (scale, k, max_dist) and the shards
    as (split, folder name, task, group), in order."""
    by_split: dict[str, list[list[str]]] = {s: [] for s in SPLITS}
    for split, name, task, group in shards:
        by_split[split].append([name, task, group])
    doc = {"format": COMPACT_FORMAT, "version": CACHE_VERSION, "params": params}
    with atomic_write(root / COMPACT_INDEX, "w") as f:
        json.dump({**doc, "shards": by_split}, f, indent=1)


def read_compact_index(
    root: str | os.PathLike,
) -> tuple[dict, dict[str, list[tuple[Path, str, str]]]]:
    """The params and the shards (folder, task, group) by split of a dataset
    stored as shards.

    Raises:
        DataError: naming the file and field for another format or version, bad
            params, a shard name that is not a plain folder name of
            `shards/<split>/`, or an unknown task/group.
    """
    path = Path(root) / COMPACT_INDEX
    doc = read_json(path, root=root)
    if not isinstance(doc, dict) or doc.get("format") != COMPACT_FORMAT:
        raise DataError(f"not an {COMPACT_FORMAT} index", path=path, field="format")
    version = doc.get("version")
    if type(version) is not int or version != CACHE_VERSION:
        raise DataError(
            f"shard version {version!r}; this sga reads "
            f"{CACHE_VERSION}: regenerate the dataset",
            path=path,
            field="version",
        )
    params = doc.get("params")
    ok = (
        isinstance(params, dict)
        and _positive(params.get("scale"))
        and isinstance(params.get("k"), int)
        and not isinstance(params.get("k"), bool)
        and params["k"] >= 0
        and (params.get("max_dist") is None or _positive(params.get("max_dist")))
    )
    if not ok:
        raise DataError(
            "needs scale > 0, an integer k >= 0 and max_dist > 0 or null",
            path=path,
            field="params",
        )
    shards = doc.get("shards")
    if not isinstance(shards, dict) or not set(shards) <= set(SPLITS):
        raise DataError(f"must map splits {SPLITS} to lists", path=path, field="shards")
    out: dict[str, list[tuple[Path, str, str]]] = {s: [] for s in SPLITS}
    seen: dict[Path, str] = {}
    for split, rows in shards.items():
        if not isinstance(rows, list):
            raise DataError("must be a list", path=path, field=f"shards.{split}")
        for j, row in enumerate(rows):
            field = f"shards.{split}[{j}]"
            if (
                not isinstance(row, list)
                or len(row) != 3
                or not all(isinstance(v, str) for v in row)
            ):
                raise DataError("must be [name, task, group]", path=path, field=field)
            name, task, group = row
            if (
                name in ("", ".", "..")
                or Path(name).name != name
                or "\\" in name
                or "\x00" in name
            ):
                raise DataError(
                    f"{name!r} is not a folder name", path=path, field=field
                )
            if (task, group) not in SHARD_KINDS:
                raise DataError(
                    f"unknown task/group {task}/{group}", path=path, field=field
                )
            d = path.parent / split / name
            inside(d, root)  # a shard folder may not link out of the dataset
            where = seen.setdefault(_resolved(d, path, field), field)
            if where != field:  # a shard counted twice, or shared between splits
                raise DataError(f"the same shard as {where}", path=path, field=field)
            _agrees(d, task, group, params, path, field)
            out[split].append((d, task, group))
    return params, out


def _resolved(d: Path, index: Path, field: str) -> Path:
    try:
        return d.resolve(strict=True)
    except (OSError, RuntimeError) as e:
        msg = f"no shard folder {d.name!r} ({type(e).__name__})"
        raise DataError(msg, path=index, field=field) from None


def _agrees(
    d: Path, task: str, group: str, params: dict, index: Path, field: str
) -> None:
    """The shard's own info.json says what the index says of it."""
    info = Shard._info(d / "info.json")
    for key, want in (
        ("task", task),
        ("group", group),
        ("k", params["k"]),
        ("max_dist", params["max_dist"]),
    ):
        if info.get(key) != want:
            raise DataError(
                f"{key} {info.get(key)!r} but the index says {want!r}",
                path=d / "info.json",
                field=key,
            )


def _positive(v: object) -> bool:
    return (
        isinstance(v, (int, float))
        and not isinstance(v, bool)
        and bool(np.isfinite(v))
        and v > 0
    )


def reedge_cache(
    shard_dirs: Sequence[Path],
    cache_dir: str | os.PathLike,
    k: int,
    max_dist: float | None,
    progress: bool = True,
) -> list[Path]:
    """Copies of `shard_dirs` under `cache_dir` with kNN edges `(k, max_dist)`;
    reuses copies already made (named by source, parameters and version)."""
    with _cache_folder(cache_dir) as cache_dir:
        out = [cache_dir / _copy_name(src, k, max_dist) for src in shard_dirs]
        _make_missing(
            zip(shard_dirs, out),
            lambda src, d: reedge_shard(src, d, k, max_dist, lock=False),
            f"re-edging {cache_dir.name}",
            "shard",
            progress,
        )
    return out


def _copy_name(src: Path, k: int, max_dist: float | None) -> str:
    """The re-edged copy's folder name: source, its info.json's mtime, params."""
    try:
        st = (src / "info.json").lstat()
    except OSError as e:
        raise DataError(f"missing ({e.strerror})", path=src / "info.json") from None
    key = json.dumps([str(src.resolve()), int(st.st_mtime), k, max_dist, CACHE_VERSION])
    return f"{src.name}-{hashlib.sha1(key.encode()).hexdigest()[:12]}"
