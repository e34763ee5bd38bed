"""A scene-retrieval index on disk: CLS descriptors + the database graphs' nodes.

T: stored scenes, Q: queries, K: candidates, Dc: CLS width, D: node descriptor
width, F: prior-feature width, R: stored nodes of all scenes.

The CLS Top-K filter of :mod:`sga.pipelines.retrieval`, grown to archives of
10^5-10^6 scene graphs:

- the CLS vectors are searched by an exact inner-product scan (``kind="flat"``),
  by FAISS's inverted file (``kind="ivf"``: k-means cells, ``nprobe`` cells
  scanned per query) or by FAISS's HNSW graph (``kind="hnsw"``: ``ef_search``
  candidates kept per query); ``"auto"`` takes HNSW from :data:`HNSW_MIN` stored
  scenes on (``bench/bench_index.py`` measured the crossover and the recall);
- the database graphs are stored as encoded nodes (the alignment encoder's
  descriptors, positions and, for a matcher with the zero-shot prior, the prior
  features), memory-mapped, so the rerank stage reads only its K candidates;
- :meth:`SceneIndex.add` extends it; :meth:`SceneIndex.save` writes the new
  scenes as one more segment (a folder written under a temporary name and
  renamed when complete: an interrupted save leaves the index as it was).

Trust (SECURITY.md): an index folder is data anyone may hand over. FAISS's own
index reader is not hardened, so no FAISS file is ever read: the vectors, the
IVF centroids and the HNSW links are stored as plain ``.npy`` arrays
(``allow_pickle=False``), checked (dtype, shape, finite, unit norm, monotone
pointers; every HNSW link names a stored scene that lives on the link's level,
so FAISS's graph walk cannot leave the arrays) and the FAISS index is built from
them on the first search. The same data gives the same index: the centroids and
links are stored, a rebuild (:meth:`SceneIndex.rebuild`) trains the centroids
with a fixed seed, and the HNSW graph is built on one thread (FAISS's insertion
is deterministic there; an HNSW build of 10^6 scenes takes minutes, which is why
its links are stored rather than rebuilt on load).

Layout of an index folder::

    index.json               format, widths, kind, nlist, segments, encoder id
    centroids.npy            [nlist, Dc] float32 (IVF only)
    hnsw-<T>-<h>/graph.json      M, entry point and top level (HNSW only)
    hnsw-<T>-<h>/levels.npy      [T] int32, 1 + the top level of each scene
    hnsw-<T>-<h>/offsets.npy     [T + 1] int64 link offsets
    hnsw-<T>-<h>/neighbors.npy   [offsets[-1]] int32 links (-1: unused slot)
    seg-00000/cls.npy        [T_s, Dc] float32, L2-normalised
    seg-00000/names.json     [T_s] scene names
    seg-00000/ptr.npy        [T_s + 1] int64 node offsets
    seg-00000/desc.npy       [R_s, D] float16
    seg-00000/pos.npy        [R_s, 3] float32
    seg-00000/feat.npy       [R_s, F] float16 (prior features; only with F > 0)
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from sga.data.durable import (
    atomic_write,
    occupied,
    recover_for_reading,
    replace_folder,
    tidy_folder,
    writer_lock,
)
from sga.data.errors import DataError
from sga.data.io import json_safe, read_json, write_json
from sga.data.pair import collate
from sga.data.safe_files import inside, read_npy
from sga.data.scene_graph import SceneGraph
from sga.models.retrieval import graphs_of_batch
from sga.pipelines.aligner import Aligner
from sga.pipelines.retrieval import (
    Database,
    build_database,
    encode_query,
    match_scores,
)

INDEX_FORMAT = 1
KINDS = ("auto", "flat", "ivf", "hnsw")
HNSW_MIN = 50_000  # "auto": HNSW from this many stored scenes on (bench_index.py)
# IVF cells scanned per query; bench_index.py, recall@20 against exact search on
# CLS vectors of rooms of 3 scans: 1.00 at 10^4, 0.98 at 10^5, 0.94 at 10^6
NPROBE = 128
HNSW_M = 16  # HNSW links per scene and level (2 M on the base level)
EF_CONSTRUCTION = 40  # HNSW candidates kept while inserting
# HNSW candidates kept per query; bench_index.py, recall@20 as above: 1.00 at
# 10^4, 0.98 at 10^5 (1.3 ms), 0.91 at 10^6 (2.1 ms; 512 gives 0.97 in 3.5 ms)
EF_SEARCH = 256
# the ranges an index file's parameters must lie in (SECURITY.md): beyond them a
# search would allocate for nothing (FAISS keeps ef_search candidates per query)
EF_SEARCH_MAX = 1 << 14
NPROBE_MAX = 1 << 16
WIDTH_MAX = 1 << 16  # CLS, descriptor and prior-feature widths
POS_MAX = 1e6  # |stored position| in metres
ENCODER_ID = re.compile(r"[0-9a-f]{16}")  # what encoder_id returns
NODE_DTYPE = np.float16  # stored descriptors / prior features
NORM_TOL = 1e-3  # |1 - ||cls||| allowed for a stored CLS vector
_SEGMENT = "seg-{:05d}"


def nlist_for(n: int) -> int:
    """IVF cells for `n` vectors: about 2 sqrt(n), at least 1 and at most n / 39
    (FAISS wants 39 training points per cell)."""
    return max(1, min(int(2 * math.sqrt(n)), n // 39))


def encoder_id(encoder: nn.Module) -> str:
    """A fingerprint of an encoder's weights: an index's node descriptors are
    only valid for the encoder that made them."""
    h = hashlib.sha256()
    for name, t in sorted(encoder.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().float().numpy().tobytes())
    return h.hexdigest()[:16]


@dataclass
class _Segment:
    """Arrays of one segment (memory-mapped when loaded, in memory when added)."""

    cls: np.ndarray  # [T_s, Dc] float32
    names: list[str]
    ptr: np.ndarray  # [T_s + 1] int64
    desc: np.ndarray  # [R_s, D]
    pos: np.ndarray  # [R_s, 3]
    feat: np.ndarray | None  # [R_s, F]
    path: Path | None = None  # None: not saved yet

    def __len__(self) -> int:
        return self.cls.shape[0]


class SceneIndex:
    """CLS descriptors of stored scene graphs, searchable, with their nodes.

    Args:
        cls_dim: CLS width Dc.
        desc_dim: node descriptor width D.
        feat_dim: prior-feature width F (0: the matcher takes no prior).
        kind: "flat", "ivf", "hnsw" or "auto" (:data:`KINDS`).
        nprobe: IVF cells scanned per query.
        encoder: :func:`encoder_id` of the alignment encoder ("": unchecked,
            in memory only: :meth:`save` needs it).
        ef_search: HNSW candidates kept per query (at least the k searched).
    """

    def __init__(
        self,
        cls_dim: int,
        desc_dim: int,
        feat_dim: int = 0,
        kind: str = "auto",
        nprobe: int = NPROBE,
        encoder: str = "",
        ef_search: int = EF_SEARCH,
    ) -> None:
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.cls_dim, self.desc_dim, self.feat_dim = cls_dim, desc_dim, feat_dim
        self.kind, self.nprobe, self.encoder = kind, nprobe, encoder
        self.ef_search = ef_search
        self.links: HNSWLinks | None = None  # stored HNSW graph (first scenes)
        self.segments: list[_Segment] = []
        self.path: Path | None = None
        self.centroids: np.ndarray | None = None
        self._index: Any = None  # the FAISS index, or None until the first search
        self._flat: np.ndarray | None = None  # exact search: all vectors
        self._index_kind = ""  # what self._index was built as
        # first scene id per segment, then the total: len() without a sum
        self._starts = np.zeros(1, dtype=np.int64)

    # ------------------------------------------------------------------ size
    def __len__(self) -> int:
        return int(self._starts[-1])

    def _append(self, seg: _Segment) -> None:
        self.segments.append(seg)
        self._starts = np.append(self._starts, self._starts[-1] + len(seg))

    @property
    def resolved_kind(self) -> str:
        """ "flat", "ivf" or "hnsw": what :meth:`search` runs at the current size."""
        if self.kind != "auto":
            return self.kind
        return "hnsw" if len(self) >= HNSW_MIN else "flat"

    # ------------------------------------------------------------------ add
    def add(
        self,
        cls: Tensor | np.ndarray,
        names: Sequence[str],
        db: Database,
    ) -> None:
        """Append scenes: CLS vectors `[T, Dc]` (normalised here), names, and the
        encoded graphs of a :class:`~sga.pipelines.retrieval.Database` of the same
        T scenes (its ``cls`` is not read)."""
        v = np.asarray(torch.as_tensor(cls).detach().cpu().float().numpy())
        t = v.shape[0] if v.ndim == 2 else -1
        if v.ndim != 2 or v.shape[1] != self.cls_dim:
            raise ValueError(f"cls must be [T, {self.cls_dim}], got {v.shape}")
        if len(names) != t or len(db) != t:
            raise ValueError(f"{t} vectors, {len(names)} names, {len(db)} graphs")
        if not np.isfinite(v).all():
            raise ValueError("cls has non-finite values")
        v = v / np.linalg.norm(v, axis=1, keepdims=True).clip(1e-12)
        mask = db.mask.cpu().numpy()
        counts = mask.sum(1).astype(np.int64)
        ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        desc = db.desc.cpu().float().numpy()[mask]
        if desc.shape[1:] != (self.desc_dim,):
            raise ValueError(f"descriptors must be {self.desc_dim} wide")
        feat = None
        if self.feat_dim:
            if db.feat is None or db.feat.shape[-1] != self.feat_dim:
                raise ValueError(f"the index stores {self.feat_dim}-d prior features")
            feat = db.feat.cpu().float().numpy()[mask].astype(NODE_DTYPE)
        seg = _Segment(
            cls=v.astype(np.float32),
            names=[str(n) for n in names],
            ptr=ptr,
            desc=desc.astype(NODE_DTYPE),
            pos=db.pos.cpu().float().numpy()[mask].astype(np.float32),
            feat=feat,
        )
        self._append(seg)
        if self._index is not None and self._index_kind == self.resolved_kind:
            with _faiss_threads(self.resolved_kind):
                self._index.add(seg.cls)  # extend the built index incrementally
        else:  # flat (or "auto" crossing HNSW_MIN): built again on the next search
            self._index, self._flat = None, None

    # ------------------------------------------------------------------ search
    def vectors(self) -> np.ndarray:
        """All CLS vectors `[T, Dc]`, read from every segment and checked
        (finite, unit norm: a stored file may have been edited)."""
        if not self.segments:
            return np.zeros((0, self.cls_dim), dtype=np.float32)
        for seg in self.segments:
            v = np.asarray(seg.cls)
            norms = np.linalg.norm(v, axis=1)
            if not np.isfinite(v).all() or (np.abs(norms - 1.0) > NORM_TOL).any():
                raise DataError(
                    "CLS vectors must be finite and of unit norm",
                    path=None if seg.path is None else seg.path / "cls.npy",
                )
        return np.ascontiguousarray(
            np.concatenate([np.asarray(s.cls) for s in self.segments]),
            dtype=np.float32,
        )

    def _build(self) -> None:
        """Build the search structure from the stored vectors (see the module)."""
        if self.resolved_kind == "flat":
            self._flat = self.vectors()
            self._index, self._index_kind = None, "flat"
            return
        faiss = _faiss()
        x = self.vectors()
        self._flat, self._index_kind = None, self.resolved_kind
        if self._index_kind == "hnsw":
            self._index = _hnsw_index(faiss, x, self.links, self.ef_search)
            return
        if self.centroids is None:
            self.centroids = train_centroids(x, nlist_for(len(x)))
        quantizer = faiss.IndexFlatIP(self.cls_dim)
        quantizer.add(self.centroids)
        index = faiss.IndexIVFFlat(
            quantizer, self.cls_dim, len(self.centroids), faiss.METRIC_INNER_PRODUCT
        )
        index.is_trained = True
        index.add(x)
        index.nprobe = min(self.nprobe, len(self.centroids))
        self._index, self._quantizer = index, quantizer

    def set_nprobe(self, nprobe: int) -> None:
        """IVF cells scanned per query, 1..:data:`NPROBE_MAX` (the built index
        follows at once)."""
        if not 1 <= nprobe <= NPROBE_MAX:
            raise ValueError(f"nprobe must lie in 1..{NPROBE_MAX}")
        self.nprobe = nprobe
        if self._index is not None and self._index_kind == "ivf":
            self._index.nprobe = min(nprobe, len(self.centroids))

    def set_ef_search(self, ef: int) -> None:
        """HNSW candidates kept per query, 1..:data:`EF_SEARCH_MAX` (the built
        index follows at once)."""
        if not 1 <= ef <= EF_SEARCH_MAX:
            raise ValueError(f"ef_search must lie in 1..{EF_SEARCH_MAX}")
        self.ef_search = ef
        if self._index is not None and self._index_kind == "hnsw":
            self._index.hnsw.efSearch = ef

    def rebuild(self) -> None:
        """Retrain the IVF centroids on every stored vector (fixed seed), or
        insert every vector into a new HNSW graph (one thread), and rebuild: the
        same stored scenes always give the same index."""
        self.centroids, self.links, self._index, self._flat = None, None, None, None
        self._build()

    def search(self, query: Tensor | np.ndarray, k: int) -> tuple[Tensor, Tensor]:
        """Top-`k` stored scenes of each query by CLS cosine.

        Args:
            query: `[Q, Dc]` (or `[Dc]`) CLS descriptors (normalised here).
            k: candidates per query.

        Returns:
            `(scores [Q, k'], ids [Q, k'])`, best first, `k' = min(k, T)`; ids
            index the stored scenes in insertion order (:meth:`names_of`).
            Where FAISS finds fewer than `k'` scenes for a query (its id -1:
            an HNSW graph with unreachable scenes, an IVF with empty cells),
            `k'` is the fewest found for any query.
        """
        q = np.asarray(torch.as_tensor(query).detach().cpu().float().numpy())
        q = np.ascontiguousarray(q.reshape(-1, self.cls_dim), dtype=np.float32)
        q = q / np.linalg.norm(q, axis=1, keepdims=True).clip(1e-12)
        kk = min(k, len(self))
        if kk == 0:
            empty = torch.zeros(q.shape[0], 0)
            return empty, empty.long()
        if self._index is None and self._flat is None:
            self._build()
        if self._flat is not None:
            sim = torch.from_numpy(q) @ torch.from_numpy(self._flat).T  # [Q, T]
            top = torch.topk(sim, kk, dim=1, sorted=True)
            return top.values, top.indices
        with _faiss_threads(self._index_kind):
            scores, ids = self._index.search(q, kk)
        found = int((ids >= 0).all(0).sum())  # FAISS sorts its -1s last
        scores, ids = scores[:, :found], ids[:, :found]
        return torch.from_numpy(scores), torch.from_numpy(ids.astype(np.int64))

    # ------------------------------------------------------------------ graphs
    def names_of(self, ids: Sequence[int] | Tensor) -> list[str]:
        """Scene names of stored ids."""
        out = []
        for i in torch.as_tensor(ids).reshape(-1).tolist():
            s, j = self._locate(i)
            out.append(self.segments[s].names[j])
        return out

    def _locate(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(f"scene id {i} outside [0, {len(self)})")
        s = int(np.searchsorted(self._starts, i, side="right") - 1)
        return s, i - int(self._starts[s])

    def graphs(self, ids: Sequence[int] | Tensor, device: str = "cpu") -> Database:
        """The stored graphs of `ids` as a small padded
        :class:`~sga.pipelines.retrieval.Database` (only their rows are read)."""
        rows, names = [], []
        for i in torch.as_tensor(ids).reshape(-1).tolist():
            s, j = self._locate(i)
            seg = self.segments[s]
            names.append(seg.names[j])
            a, b = int(seg.ptr[j]), int(seg.ptr[j + 1])
            parts = [np.asarray(seg.desc[a:b]), np.asarray(seg.pos[a:b])]
            parts.append(None if seg.feat is None else np.asarray(seg.feat[a:b]))
            for name, x in zip(("desc", "pos", "feat"), parts, strict=True):
                if x is not None and not np.isfinite(x).all():
                    raise DataError(
                        f"scene {j} has non-finite values",
                        path=None if seg.path is None else seg.path / f"{name}.npy",
                    )
            if parts[1].size and np.abs(parts[1]).max() > POS_MAX:
                raise DataError(
                    f"scene {j} has positions beyond {POS_MAX:g} m",
                    path=None if seg.path is None else seg.path / "pos.npy",
                )
            rows.append(parts)
        k = len(rows)
        n = max((r[0].shape[0] for r in rows), default=0)
        desc = torch.zeros(k, n, self.desc_dim)
        pos = torch.zeros(k, n, 3)
        mask = torch.zeros(k, n, dtype=torch.bool)
        feat = torch.zeros(k, n, self.feat_dim) if self.feat_dim else None
        for r, (d, p, f) in enumerate(rows):
            m = d.shape[0]
            desc[r, :m] = torch.from_numpy(d.astype(np.float32))
            pos[r, :m] = torch.from_numpy(p.astype(np.float32))
            mask[r, :m] = True
            if feat is not None:
                feat[r, :m] = torch.from_numpy(f.astype(np.float32))
        return Database(
            pos=pos.to(device),
            desc=desc.to(device),
            mask=mask.to(device),
            cls=None,
            names=names,
            feat=None if feat is None else feat.to(device),
        )

    # ------------------------------------------------------------------ disk
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the index to the folder `path`, crash-safely (SECURITY.md,
        "Writers"), holding its writer lock.

        Saving to the folder the index was loaded from (or last saved to) adds
        the scenes added since as a new segment and then updates `index.json`:
        a kill leaves the index as it was. Any other folder gets a complete copy
        that replaces the folder in one step (:func:`~sga.data.durable.replace_folder`).

        Args:
            path: the index folder.
            overwrite: replace a folder at `path` that is not this index's.

        Raises:
            FileExistsError: `path` exists, is not empty and is not this index's
                folder, and `overwrite` is False.
        """
        path = Path(path)
        if not ENCODER_ID.fullmatch(self.encoder):
            raise ValueError(
                "an index on disk names the encoder of its node descriptors: "
                "construct it with encoder=encoder_id(...)"
            )
        if self.path is not None and path.resolve() == self.path.resolve():
            with writer_lock(path):
                tidy_folder(path)  # what a killed save left
                self._write(path)
            return path
        if occupied(path) and not overwrite:
            raise FileExistsError(
                f"{path} exists: pass overwrite=True (--overwrite) to replace it, "
                "or load it and add to it (--add)"
            )
        for seg in self.segments:
            seg.path = None  # a copy: write them all
        with replace_folder(path) as tmp:
            self._write(tmp)
        for seg in self.segments:
            seg.path = path / seg.path.name
        self.path = path
        return path

    def _write(self, path: Path) -> None:
        """Unsaved segments, the search structure and `index.json` into the
        folder `path` (whose writer lock is held)."""
        names = []
        for i, seg in enumerate(self.segments):
            name = _SEGMENT.format(i)
            if seg.path is None:
                _write_segment(path / name, seg)
                seg.path = path / name
            names.append(name)
        kind = self.resolved_kind
        if kind in ("ivf", "hnsw") and self._index is None:
            self._build()
        if kind == "ivf":
            _write_array(path / "centroids.npy", self.centroids)
        old_links = sorted(path.glob("hnsw-*"))
        links = None
        if kind == "hnsw" and len(self):
            if self.links is None or len(self.links) != len(self):
                self.links = HNSWLinks.of(self._index)  # else: as loaded
            links = self.links.folder_name()
            if not (path / links).is_dir():
                self.links.write(path / links)
        meta = {
            "format": INDEX_FORMAT,
            "cls_dim": self.cls_dim,
            "desc_dim": self.desc_dim,
            "feat_dim": self.feat_dim,
            "kind": self.kind,
            "nprobe": self.nprobe,
            "encoder": self.encoder,
            "segments": names,
            "scenes": len(self),
            "centroids": kind == "ivf",
            "ef_search": self.ef_search,
            "hnsw": links,
        }
        write_json(path / "index.json", meta)
        for old in old_links:  # after index.json names the new graph
            if old.name != links:
                shutil.rmtree(old, ignore_errors=True)
        self.path = path

    def extend(self, other: SceneIndex) -> None:
        """Append the scenes of `other` (same widths and encoder) after these."""
        mine = (self.cls_dim, self.desc_dim, self.feat_dim, self.encoder)
        theirs = (other.cls_dim, other.desc_dim, other.feat_dim, other.encoder)
        if mine != theirs:
            raise DataError(
                f"widths and encoder (cls, desc, feat, encoder) {mine}; the scenes "
                f"to add have {theirs}",
                path=None if self.path is None else self.path / "index.json",
            )
        for seg in other.segments:
            self._append(dataclasses.replace(seg, path=None))  # not saved here
        self._index, self._flat = None, None

    @classmethod
    def load(cls, path: str | os.PathLike) -> SceneIndex:
        """Open an index folder: every array is memory-mapped and checked; the
        FAISS index is built on the first search.

        Raises:
            DataError: a missing, malformed or inconsistent file (naming it and
                the field).
        """
        path = Path(path)
        recover_for_reading(path)  # a replacement (--overwrite) that a kill cut
        meta_path = path / "index.json"
        if not meta_path.is_file():
            raise DataError("not a scene index (no index.json)", path=meta_path)
        meta = read_json(meta_path, root=path)
        if not isinstance(meta, dict):
            raise DataError("expected an object", path=meta_path)
        if meta.get("format") != INDEX_FORMAT:
            raise DataError(
                f"index format {meta.get('format')!r}; this sga reads {INDEX_FORMAT}",
                path=meta_path,
                field="format",
            )
        meta.setdefault("ef_search", EF_SEARCH)  # written from format 1's sga 0.x on
        for key in ("cls_dim", "desc_dim", "feat_dim", "nprobe", "scenes", "ef_search"):
            v = meta.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DataError("must be a count", path=meta_path, field=key)
        limits = {"cls_dim": WIDTH_MAX, "desc_dim": WIDTH_MAX, "feat_dim": WIDTH_MAX}
        limits.update(nprobe=NPROBE_MAX, ef_search=EF_SEARCH_MAX)
        for key, most in limits.items():
            least = 0 if key == "feat_dim" else 1
            if not least <= meta[key] <= most:
                raise DataError(
                    f"must lie in {least}..{most}, got {meta[key]}",
                    path=meta_path,
                    field=key,
                )
        if meta.get("kind") not in KINDS:
            raise DataError(f"must be one of {KINDS}", path=meta_path, field="kind")
        if not (
            isinstance(meta.get("encoder"), str)
            and ENCODER_ID.fullmatch(meta["encoder"])
        ):  # the check of the encoder cannot be switched off by the file
            raise DataError(
                "must be the 16 hex digits of encoder_id",
                path=meta_path,
                field="encoder",
            )
        segs = meta.get("segments")
        if not isinstance(segs, list) or not all(
            isinstance(s, str) and s == _SEGMENT.format(i) for i, s in enumerate(segs)
        ):
            raise DataError(
                "must list seg-00000, seg-00001, ...", path=meta_path, field="segments"
            )
        index = cls(
            meta["cls_dim"],
            meta["desc_dim"],
            meta["feat_dim"],
            meta["kind"],
            meta["nprobe"],
            meta["encoder"],
            meta["ef_search"],
        )
        for s in segs:
            index._append(_read_segment(path / s, index, path))
        if len(index) != meta["scenes"]:
            raise DataError(
                f"{len(index)} scenes in the segments", path=meta_path, field="scenes"
            )
        if meta.get("centroids") is True:
            c = _read_array(
                path / "centroids.npy", np.float32, (None, index.cls_dim), root=path
            )
            if not 1 <= c.shape[0] <= max(len(index), 1):
                raise DataError("needs 1 to T centroids", path=path / "centroids.npy")
            norms = np.linalg.norm(c, axis=1)
            if not np.isfinite(c).all() or (np.abs(norms - 1.0) > NORM_TOL).any():
                raise DataError(
                    "centroids must be finite and of unit norm",
                    path=path / "centroids.npy",
                )
            index.centroids = np.array(c, dtype=np.float32)  # small: in memory
        links = meta.get("hnsw")
        if links is not None:
            if not (
                isinstance(links, str)
                and re.fullmatch(r"hnsw-(\d{9})-[0-9a-f]{12}", links)
                and int(links[5:14]) == len(index)
            ):
                raise DataError(
                    f"must be null or hnsw-{len(index):09d}-<12 hex digits>",
                    path=meta_path,
                    field="hnsw",
                )
            index.links = HNSWLinks.read(path / links, len(index), root=path)
        index.path = path
        return index

    def check_encoder(self, encoder: nn.Module) -> None:
        """Refuse (DataError) an alignment encoder other than the one the nodes
        were encoded with (the stored descriptors would mean nothing to its
        matcher)."""
        width = getattr(encoder, "out_dim", self.desc_dim)
        if width != self.desc_dim:
            raise DataError(
                f"the index stores {self.desc_dim}-d node descriptors, this "
                f"alignment encoder makes {width}-d ones: rebuild the index",
                path=None if self.path is None else self.path / "index.json",
                field="desc_dim",
            )
        if self.encoder and encoder_id(encoder) != self.encoder:
            raise DataError(
                "this index was built with another alignment encoder: rebuild it "
                "(build_index) for this checkpoint",
                path=None if self.path is None else self.path / "index.json",
                field="encoder",
            )

    def disk_bytes(self) -> int:
        """Bytes of the saved folder (0 before :meth:`save`)."""
        if self.path is None:
            return 0
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())


def _faiss() -> Any:
    try:
        import faiss
    except ImportError:
        raise ImportError(
            "an IVF or HNSW scene index needs FAISS: pip install 'sga[faiss]' "
            "(faiss-cpu)"
        ) from None
    return faiss


@contextlib.contextmanager
def _faiss_threads(kind: str) -> Iterator[None]:
    """FAISS on one OpenMP thread while an HNSW graph is built or searched: its
    insertion is deterministic only there, and a single query gains nothing
    from threads. (IVF and flat are left as they are.)"""
    if kind != "hnsw":
        yield
        return
    faiss = _faiss()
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
        faiss = _faiss()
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
        _write_folder(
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
            np.array(_read_array(path / "levels.npy", np.int32, (n,), root=root)),
            np.array(_read_array(path / "offsets.npy", np.int64, (n + 1,), root=root)),
            np.array(_read_array(path / "neighbors.npy", np.int32, (None,), root=root)),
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
    faiss = _faiss()
    index = faiss.IndexHNSWFlat(1, m, faiss.METRIC_INNER_PRODUCT)  # kept alive
    return faiss.vector_to_array(index.hnsw.cum_nneighbor_per_level).astype(np.int64)


def _hnsw_index(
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
    with _faiss_threads("hnsw"):
        if done < len(x):
            index.add(x[done:])
    return index


def train_centroids(x: np.ndarray, nlist: int, seed: int = 0) -> np.ndarray:
    """Spherical k-means centroids `[nlist, Dc]` of unit vectors `x`, seeded
    (FAISS's k-means on a seeded sample of at most 64 points per cell)."""
    faiss = _faiss()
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


def _write_array(path: Path, a: np.ndarray) -> None:
    """`.npy` under a temporary name, renamed when complete (a reader that has
    the old file memory-mapped keeps it)."""
    with atomic_write(path) as f:
        np.save(f, a, allow_pickle=False)


def _write_segment(path: Path, seg: _Segment) -> None:
    """One segment folder, written under a temporary name and renamed."""
    arrays = {"cls": seg.cls, "ptr": seg.ptr, "desc": seg.desc, "pos": seg.pos}
    if seg.feat is not None:
        arrays["feat"] = seg.feat
    _write_folder(path, arrays, {"names": seg.names})


def _write_folder(path: Path, arrays: dict[str, Any], jsons: dict[str, Any]) -> None:
    """Folder `path` of `<name>.npy` arrays and `<name>.json` documents, written
    by :func:`~sga.data.durable.replace_folder` (the caller holds the index's
    writer lock)."""
    with replace_folder(path, lock=False) as tmp:
        for name, a in arrays.items():
            np.save(tmp / f"{name}.npy", np.asarray(a), allow_pickle=False)
        for name, doc in jsons.items():
            text = json.dumps(json_safe(doc), allow_nan=False)
            (tmp / f"{name}.json").write_text(text, encoding="utf-8")


def _read_array(
    path: Path,
    kind: type,
    shape: tuple[int | None, ...],
    mmap: bool = True,
    root: Path | None = None,
) -> np.ndarray:
    """A checked `.npy` array (:func:`~sga.data.safe_files.read_npy`: a regular
    file inside `root`, its header checked against its size): dtype `kind`,
    `shape` (None = any)."""
    a = read_npy(path, mmap=mmap, root=root)
    ok = a.dtype == np.dtype(kind) and a.ndim == len(shape)
    ok = ok and all(w is None or a.shape[i] == w for i, w in enumerate(shape))
    if not ok:
        want = "[" + ", ".join("*" if w is None else str(w) for w in shape) + "]"
        raise DataError(
            f"expected {np.dtype(kind).name} {want}, got {a.dtype.name} "
            f"{list(a.shape)}",
            path=path,
        )
    return a


def _read_segment(path: Path, index: SceneIndex, root: Path) -> _Segment:
    """Open and check one segment folder of the index folder `root` (pointers,
    widths, norms; node rows are checked for finiteness when a candidate is
    read)."""
    inside(path, root)
    cls = _read_array(path / "cls.npy", np.float32, (None, index.cls_dim), root=root)
    t = cls.shape[0]
    ptr = _read_array(path / "ptr.npy", np.int64, (t + 1,), mmap=False, root=root)
    r = int(ptr[-1]) if t + 1 else 0
    if ptr[0] != 0 or (np.diff(ptr) < 0).any():
        raise DataError(
            "node offsets must start at 0 and never decrease", path=path / "ptr.npy"
        )
    desc = _read_array(path / "desc.npy", NODE_DTYPE, (r, index.desc_dim), root=root)
    pos = _read_array(path / "pos.npy", np.float32, (r, 3), root=root)
    feat = None
    if index.feat_dim:
        feat = _read_array(
            path / "feat.npy", NODE_DTYPE, (r, index.feat_dim), root=root
        )
    names = read_json(path / "names.json", root=root)
    if (
        not isinstance(names, list)
        or len(names) != t
        or not all(isinstance(n, str) for n in names)
    ):
        raise DataError(f"must be a list of {t} strings", path=path / "names.json")
    return _Segment(cls, names, ptr, desc, pos, feat, path)


@torch.no_grad()
def build_index(
    pair_model: nn.Module,
    graphs: Sequence[dict],
    retrieval_model: nn.Module,
    names: Sequence[str] | None = None,
    kind: str = "auto",
    chunk: int = 256,
    index: SceneIndex | None = None,
) -> SceneIndex:
    """Encode scene graphs (nodes with the alignment encoder, CLS with the
    retrieval model) `chunk` at a time and add them to `index` (a new one when
    None: widths and encoder id from the models).

    Args:
        pair_model: :class:`~sga.models.PairModel` of the rerank.
        graphs: the scene graphs (``sga.models.retrieval`` graph dicts).
        retrieval_model: the CLS model (its encoder may be the pair model's).
        names: a name per graph (default: running numbers).
        kind: search structure of a new index (:data:`KINDS`).
        chunk: graphs encoded per call.
        index: an index to extend.
    """
    names = list(names) if names is not None else [str(i) for i in range(len(graphs))]
    if len(names) != len(graphs):
        raise ValueError(f"{len(graphs)} graphs but {len(names)} names")
    for a in range(0, len(graphs), chunk):
        db = build_database(
            pair_model, graphs[a : a + chunk], retrieval_model, names[a : a + chunk]
        )
        if index is None:
            index = SceneIndex(
                db.cls.shape[1],
                db.desc.shape[2],
                0 if db.feat is None else db.feat.shape[2],
                kind,
                encoder=encoder_id(pair_model.encoder),
            )
        index.add(db.cls, db.names, db)
    if index is None:
        raise ValueError("no graphs to index")
    return index


@torch.no_grad()
def rerank_indexed(
    pair_model: nn.Module,
    query: dict,
    index: SceneIndex,
    retrieval_model: nn.Module,
    k: int = 20,
    method: str = "weighted",
    allocator: str = "mcf",
    params: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """:func:`~sga.pipelines.retrieval.rerank` ("direct" or "weighted") on a
    :class:`SceneIndex`: encode the query, CLS Top-`k` from the index, match the
    `k` candidates read from disk, rerank.

    Returns:
        `best` (stored id), `name`, `candidates` `[K]` ids, `scores` `[K]`,
        `time_s` and `filter_s` (the CLS search alone).
    """
    if method not in ("direct", "weighted"):
        raise ValueError(f"method must be 'direct' or 'weighted', got {method!r}")
    t0 = time.perf_counter()
    q_desc, q_cls = encode_query(pair_model, query, retrieval_model)
    t1 = time.perf_counter()
    cos, ids = index.search(q_cls, k)
    filter_s = time.perf_counter() - t1
    cos, ids = cos[0], ids[0]
    db = index.graphs(ids, device=str(q_desc[0].device))
    cand = torch.arange(len(db), device=q_desc[0].device)
    s = match_scores(pair_model, query, db, cand, allocator, params, query_desc=q_desc)
    if method == "weighted":
        s = cos.to(s.device) * s
    j = int(s.argmax()) if s.numel() else -1
    return {
        "best": int(ids[j]) if j >= 0 else -1,
        "name": db.names[j] if j >= 0 else None,
        "candidates": ids,
        "scores": s,
        "time_s": time.perf_counter() - t0,
        "filter_s": filter_s,
    }


def model_graph(aligner: Aligner, graph: SceneGraph) -> dict:
    """The model's graph dict (:mod:`sga.models.retrieval`) of a SceneGraph, made
    by the Aligner's own conversion (its kNN edges and feature checks)."""
    return graphs_of_batch(collate([aligner.pair(graph, graph)]), 1)[0]


def graph_files(paths: Sequence[str]) -> list[Path]:
    """Files as given; folders searched for ``topology_map.json`` (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(p.rglob("topology_map.json")) if p.is_dir() else [p]
    return out


def scene_name(path: Path) -> str:
    """A stored scene's name: the folder of a ``topology_map.json``, else the
    file name without its suffix."""
    return path.parent.name if path.name == "topology_map.json" else path.stem
