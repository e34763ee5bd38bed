"""Writing shards: a released pair pickle (or the synthetic generator's pairs)
into one crash-safe shard folder, and a shard's kNN edges rebuilt.
P: pairs, G: unique graphs, T: nodes, E: edges.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import stat
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch

from sga.data.cache.arrays import (
    CACHE_VERSION,
    FEATURE_DTYPE,
    NODE_ARRAYS,
    PAIR_ARRAYS,
    SourceFile,
)
from sga.data.cache.shard import Shard
from sga.data.durable import (
    replace_folder,
)
from sga.data.errors import DataError
from sga.data.io import (
    PAIR_KEYS,
    check_sample,
    load_scannet_sg_pickle,
)
from sga.data.scene_graph import knn_edges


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
        k: neighbours of the kNN edges stored with every graph.
        max_dist: their longest edge (None: no limit).
        task: what the pairs are (``f2s``/``s2s``).
        group: their group (self, cross, ...).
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
