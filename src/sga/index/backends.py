"""The search structures behind a scene index: FAISS's IVF and HNSW, built from
plain arrays (no FAISS file is ever read), and the HNSW links as checked arrays.

T: stored scenes, Dc: CLS width.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.errors import DataError
from sga.data.io import read_json
from sga.data.safe_files import inside
from sga.index.files import read_array, write_folder
from sga.index.format import EF_CONSTRUCTION, HNSW_M


def nlist_for(n: int) -> int:
    """IVF cells for `n` vectors: about 2 sqrt(n), at least 1 and at most n / 39
    (FAISS wants 39 training points per cell)."""
    return max(1, min(int(2 * math.sqrt(n)), n // 39))


def faiss_module() -> Any:
    try:
        import faiss
    except ImportError:
        raise ImportError(
            "an IVF or HNSW scene index needs FAISS: pip install 'sga[faiss]' "
            "(faiss-cpu)"
        ) from None
    return faiss


@contextlib.contextmanager
def faiss_threads(kind: str) -> Iterator[None]:
    """FAISS on one OpenMP thread while an HNSW graph is built or searched: its
    insertion is deterministic only there, and a single query gains nothing
    from threads. (IVF and flat are left as they are.)"""
    if kind != "hnsw":
        yield
        return
    faiss = faiss_module()
    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(before)


@dataclass
class HNSWLinks:
    """The links of a FAISS HNSW graph of T scenes, as plain checked arrays.

    Attributes:
        levels: `[T]` int32, 1 + the top level of each scene.
        offsets: `[T + 1]` int64, where each scene's link slots start.
        neighbors: `[offsets[-1]]` int32 stored-scene ids (-1: an unused slot).
        m: links per scene and level (2 m on level 0).
        entry_point: where every search starts, a scene of the top level.
        max_level: the top level.
    """

    levels: np.ndarray
    offsets: np.ndarray
    neighbors: np.ndarray
    m: int
    entry_point: int
    max_level: int

    def __len__(self) -> int:
        return int(self.levels.shape[0])

    @classmethod
    def of(cls, index: Any) -> HNSWLinks:
        """The links of a built ``faiss.IndexHNSWFlat``."""
        faiss = faiss_module()
        h = index.hnsw
        return cls(
            faiss.vector_to_array(h.levels).astype(np.int32),
            faiss.vector_to_array(h.offsets).astype(np.int64),
            faiss.vector_to_array(h.neighbors).astype(np.int32),
            int(h.nb_neighbors(1)),
            int(h.entry_point),
            int(h.max_level),
        )

    def folder_name(self) -> str:
        """`hnsw-<T>-<digest>`: a new graph is written beside the old one, so an
        interrupted save leaves the folder that index.json names intact."""
        h = hashlib.sha1(json.dumps([self.m, self.entry_point]).encode())
        for a in (self.levels, self.neighbors):
            h.update(np.ascontiguousarray(a).tobytes())
        return f"hnsw-{len(self):09d}-{h.hexdigest()[:12]}"

    def write(self, path: Path) -> None:
        """The three arrays in folder `path`, written under a temporary name and
        renamed when complete."""
        graph = {"m": self.m, "entry_point": self.entry_point}
        write_folder(
            path,
            {n: getattr(self, n) for n in ("levels", "offsets", "neighbors")},
            {"graph": {**graph, "max_level": self.max_level}},
        )

    @classmethod
    def read(cls, path: Path, n: int, root: Path | None = None) -> HNSWLinks:
        """Read and check the links of `n` stored scenes (see :meth:`check`)
        from the folder `path` of the index folder `root`."""
        root = path if root is None else root
        inside(path, root)
        graph = read_json(path / "graph.json", root=root)
        if not isinstance(graph, dict):
            raise DataError("expected an object", path=path / "graph.json")
        for key in ("m", "entry_point", "max_level"):
            v = graph.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DataError("must be a count", path=path / "graph.json", field=key)
        if not 2 <= graph["m"] <= 256:
            raise DataError("must lie in 2..256", path=path / "graph.json", field="m")
        links = cls(
            np.array(read_array(path / "levels.npy", np.int32, (n,), root=root)),
            np.array(read_array(path / "offsets.npy", np.int64, (n + 1,), root=root)),
            np.array(read_array(path / "neighbors.npy", np.int32, (None,), root=root)),
            graph["m"],
            graph["entry_point"],
            graph["max_level"],
        )
        links.check(path)
        return links

    def check(self, path: Path | None = None) -> None:
        """DataError unless FAISS can walk these links without leaving them.

        FAISS reads a scene's level-l links at `offsets[i] + cum[l]` up to
        `cum[l + 1]` (`cum`: the cumulative slots per level of M), follows each
        id until the first -1 and reads that scene's level-l links next; so
        levels lie in 1..len(cum) - 1, every scene has exactly its levels'
        slots, every link of level l is -1 or a scene whose levels exceed l,
        and the search starts at a scene of the top level.
        """
        where = path or Path("<hnsw links>")
        n = len(self)
        cum = _hnsw_cum(self.m)
        lv, off, nb = self.levels, self.offsets, self.neighbors
        if n and (lv.min() < 1 or lv.max() > len(cum) - 1):
            raise DataError(
                f"levels must lie in 1..{len(cum) - 1}", path=where / "levels.npy"
            )
        if off[0] != 0 or not np.array_equal(np.diff(off), cum[lv]):
            raise DataError(
                f"offsets must give each scene the slots of its levels (M = {self.m})",
                path=where / "offsets.npy",
            )
        if nb.shape[0] != off[-1]:
            raise DataError(
                f"expected {int(off[-1])} links, got {nb.shape[0]}",
                path=where / "neighbors.npy",
            )
        if nb.size and (nb.min() < -1 or nb.max() >= n):
            raise DataError(
                f"a link names no stored scene (0..{n - 1} or -1)",
                path=where / "neighbors.npy",
            )
        # the level of each slot: its place within its scene, against cum
        place = np.arange(nb.shape[0], dtype=np.int64) - np.repeat(off[:-1], cum[lv])
        slot_level = np.searchsorted(cum, place, side="right") - 1
        real = nb >= 0
        if (lv[nb[real]] <= slot_level[real]).any():
            raise DataError(
                "a link of level l names a scene that has no level l",
                path=where / "neighbors.npy",
            )
        top = int(lv.max()) - 1 if n else -1
        if self.max_level != top or not (
            0 <= self.entry_point < n and lv[self.entry_point] - 1 == top
        ):
            raise DataError(
                f"the entry point must be a scene of the top level, {top}",
                path=where / "graph.json",
                field="entry_point",
            )


def _hnsw_cum(m: int) -> np.ndarray:
    """FAISS's cumulative link slots per level for M = `m` (2 M on level 0)."""
    faiss = faiss_module()
    index = faiss.IndexHNSWFlat(1, m, faiss.METRIC_INNER_PRODUCT)  # kept alive
    return faiss.vector_to_array(index.hnsw.cum_nneighbor_per_level).astype(np.int64)


def hnsw_index(
    faiss: Any, x: np.ndarray, links: HNSWLinks | None, ef_search: int
) -> Any:
    """An ``IndexHNSWFlat`` (inner product) of the vectors `x`: the stored
    `links` restored for its first scenes, the rest inserted (one thread)."""
    m = HNSW_M if links is None else links.m
    index = faiss.IndexHNSWFlat(x.shape[1], m, faiss.METRIC_INNER_PRODUCT)
    index.hnsw.efConstruction = EF_CONSTRUCTION
    index.hnsw.efSearch = ef_search
    done = 0
    if links is not None and 0 < len(links) <= len(x):
        h = index.hnsw
        faiss.copy_array_to_vector(links.levels, h.levels)
        faiss.copy_array_to_vector(links.offsets.astype(np.uint64), h.offsets)
        faiss.copy_array_to_vector(links.neighbors, h.neighbors)
        h.entry_point, h.max_level = links.entry_point, links.max_level
        done = len(links)
        index.storage.add(x[:done])
        index.ntotal = done
    with faiss_threads("hnsw"):
        if done < len(x):
            index.add(x[done:])
    return index


def train_centroids(x: np.ndarray, nlist: int, seed: int = 0) -> np.ndarray:
    """Spherical k-means centroids `[nlist, Dc]` of unit vectors `x`, seeded
    (FAISS's k-means on a seeded sample of at most 64 points per cell)."""
    faiss = faiss_module()
    km = faiss.Kmeans(
        x.shape[1],
        nlist,
        niter=20,
        seed=seed,
        spherical=True,
        max_points_per_centroid=64,
        verbose=False,
    )
    km.train(np.ascontiguousarray(x, dtype=np.float32))
    return np.ascontiguousarray(km.centroids, dtype=np.float32)
