"""The scene index: a searchable store of CLS descriptors with the stored scenes'
encoded nodes, in segments on disk (the folder layout: :mod:`sga.index`).

T: stored scenes, Q: queries, K: candidates, Dc: CLS width.

One file past 500 lines on purpose: :class:`SceneIndex` is one class (add,
search, save, load and their checks share its state); its format, backends and
array IO are their own modules.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from sga.data.durable import (
    occupied,
    recover_for_reading,
    replace_folder,
    tidy_folder,
    writer_lock,
)
from sga.data.errors import DataError
from sga.data.io import read_json, write_json
from sga.data.scene_graph import SceneGraph
from sga.index.backends import (
    HNSWLinks,
    faiss_module,
    faiss_threads,
    hnsw_index,
    nlist_for,
    train_centroids,
)
from sga.index.database import Database
from sga.index.files import (
    read_array,
    read_segment,
    write_array,
    write_segment,
)
from sga.index.format import (
    EF_SEARCH,
    EF_SEARCH_MAX,
    ENCODER_ID,
    HNSW_MIN,
    INDEX_FORMAT,
    KINDS,
    NODE_DTYPE,
    NORM_TOL,
    NPROBE,
    NPROBE_MAX,
    POS_MAX,
    SEGMENT_NAME,
    WIDTH_MAX,
    Segment,
    encoder_id,
)
from sga.index.graphs import (
    StoredGraphs,
    graph_widths,
    pack_graphs,
    read_graphs,
    scene_graph,
    stored_widths,
)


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
        graph_widths: `(Dt, Dv)`, the text / visual widths of the scenes'
            graphs stored beside their encoded nodes (:mod:`sga.index.graphs`:
            what a relocalisation map verifies against), or None: no graphs.
            A new index takes them from the first scenes added with graphs.
        retrieval: :func:`encoder_id` of the CLS model whose vectors it
            stores ("": unchecked; an index written before it was kept).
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
        graph_widths: tuple[int, int] | None = None,
        retrieval: str = "",
    ) -> None:
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.cls_dim, self.desc_dim, self.feat_dim = cls_dim, desc_dim, feat_dim
        self.kind, self.nprobe, self.encoder = kind, nprobe, encoder
        self.ef_search = ef_search
        self.graph_widths = None if graph_widths is None else tuple(graph_widths)
        self.retrieval = retrieval
        self.links: HNSWLinks | None = None  # stored HNSW graph (first scenes)
        self.segments: list[Segment] = []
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

    @property
    def _meta_path(self) -> Path | None:
        """`index.json` of the folder the index lives in (None: in memory)."""
        return None if self.path is None else self.path / "index.json"

    def _append(self, seg: Segment) -> None:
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
        graphs: Sequence[SceneGraph] | None = None,
    ) -> None:
        """Append scenes: CLS vectors `[T, Dc]` (normalised here), names, the
        encoded graphs of a :class:`~sga.index.Database` of the same
        T scenes (its ``cls`` is not read) and, for an index that keeps them
        (`graph_widths`), the scenes' own graphs (:mod:`sga.index.graphs`)."""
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
        stored = self._pack(graphs, t, db)
        feat = None
        if self.feat_dim:
            if db.feat is None or db.feat.shape[-1] != self.feat_dim:
                raise ValueError(f"the index stores {self.feat_dim}-d prior features")
            feat = db.feat.cpu().float().numpy()[mask].astype(NODE_DTYPE)
        seg = Segment(
            cls=v.astype(np.float32),
            names=[str(n) for n in names],
            ptr=ptr,
            desc=desc.astype(NODE_DTYPE),
            pos=db.pos.cpu().float().numpy()[mask].astype(np.float32),
            feat=feat,
            graphs=stored,
        )
        self._append(seg)
        if self._index is not None and self._index_kind == self.resolved_kind:
            with faiss_threads(self.resolved_kind):
                self._index.add(seg.cls)  # extend the built index incrementally
        else:  # flat (or "auto" crossing HNSW_MIN): built again on the next search
            self._index, self._flat = None, None

    def _pack(
        self, graphs: Sequence[SceneGraph] | None, t: int, db: Database
    ) -> StoredGraphs | None:
        """The graphs of `t` scenes to add, checked against the index's widths
        and against `db`'s nodes (None: the index keeps no graphs)."""
        if graphs is None:
            if self.graph_widths is not None:
                raise ValueError("this index keeps the scenes' graphs: pass graphs")
            return None
        if self.graph_widths is None:
            if len(self):
                raise ValueError("this index keeps no graphs of its first scenes")
            self.graph_widths = graph_widths(graphs[0]) if graphs else (0, 0)
        counts = db.mask.sum(1).tolist()
        if len(graphs) != t or [g.num_nodes for g in graphs] != counts:
            raise ValueError("the graphs must be the T scenes encoded in db")
        return pack_graphs(graphs, self.graph_widths)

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
        faiss = faiss_module()
        x = self.vectors()
        self._flat, self._index_kind = None, self.resolved_kind
        if self._index_kind == "hnsw":
            self._index = hnsw_index(faiss, x, self.links, self.ef_search)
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
        with faiss_threads(self._index_kind):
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

    def node_count(self, i: int) -> int:
        """How many nodes stored scene `i` has."""
        s, j = self._locate(int(i))
        return int(self.segments[s].ptr[j + 1] - self.segments[s].ptr[j])

    def vector(self, i: int) -> np.ndarray:
        """The stored CLS vector `[Dc]` of scene `i` (unit norm)."""
        s, j = self._locate(int(i))
        return np.array(self.segments[s].cls[j], dtype=np.float32)  # a copy

    def _locate(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(f"scene id {i} outside [0, {len(self)})")
        s = int(np.searchsorted(self._starts, i, side="right") - 1)
        return s, i - int(self._starts[s])

    def scene_graph(self, i: int) -> SceneGraph:
        """Stored scene `i` as a :class:`SceneGraph` (ids, labels, positions,
        box sizes, text and visual features; no edges, upright boxes), named by
        its scene name (``meta["source"]``).

        Raises:
            ValueError: the index keeps no graphs.
            DataError: rows that are not finite or out of range, naming the file.
        """
        if self.graph_widths is None:
            raise ValueError(
                "this index keeps no scene graphs: build it again with graphs "
                "(python -m sga.index build keeps them)"
            )
        s, j = self._locate(int(i))
        seg = self.segments[s]
        a, b = int(seg.ptr[j]), int(seg.ptr[j + 1])
        return scene_graph(seg.graphs, j, a, b, seg.pos[a:b], seg.names[j], seg.path)

    def graphs(self, ids: Sequence[int] | Tensor, device: str = "cpu") -> Database:
        """The stored graphs of `ids` as a small padded
        :class:`~sga.index.Database` (only their rows are read)."""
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
            name = SEGMENT_NAME.format(i)
            if seg.path is None:
                write_segment(path / name, seg)
                seg.path = path / name
            names.append(name)
        kind = self.resolved_kind
        if kind in ("ivf", "hnsw") and self._index is None:
            self._build()
        if kind == "ivf":
            write_array(path / "centroids.npy", self.centroids)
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
            "retrieval": self.retrieval,
            "graphs": None
            if self.graph_widths is None
            else dict(zip(("text_dim", "vl_dim"), self.graph_widths, strict=True)),
        }
        write_json(path / "index.json", meta)
        for old in old_links:  # after index.json names the new graph
            if old.name != links:
                shutil.rmtree(old, ignore_errors=True)
        self.path = path

    def extend(self, other: SceneIndex) -> None:
        """Append the scenes of `other` (same widths and encoder) after these."""
        if self.graph_widths is None and other.graph_widths is not None:
            raise DataError(
                "was built before scene graphs were kept: rebuild it "
                "(python -m sga.index build --overwrite)",
                path=self._meta_path,
                field="graphs",
            )
        if self.graph_widths != other.graph_widths:
            raise DataError(
                f"keeps graphs with text / visual widths {self.graph_widths}; the "
                f"scenes to add have {other.graph_widths} (an index keeps one set "
                "of modalities)",
                path=self._meta_path,
                field="graphs",
            )
        if self.retrieval and other.retrieval and self.retrieval != other.retrieval:
            raise DataError(
                "was built with another retrieval (CLS) checkpoint: its vectors "
                "and the new ones are not comparable",
                path=self._meta_path,
                field="retrieval",
            )
        mine = (self.cls_dim, self.desc_dim, self.feat_dim, self.encoder)
        theirs = (other.cls_dim, other.desc_dim, other.feat_dim, other.encoder)
        if mine != theirs:
            raise DataError(
                f"widths and encoder (cls, desc, feat, encoder) {mine}; the scenes "
                f"to add have {theirs}",
                path=self._meta_path,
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
            isinstance(s, str) and s == SEGMENT_NAME.format(i)
            for i, s in enumerate(segs)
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
            stored_widths(meta.get("graphs"), meta_path),
            _retrieval_id(meta.get("retrieval", ""), meta_path),
        )
        for s in segs:
            widths = (index.cls_dim, index.desc_dim, index.feat_dim)
            seg = read_segment(path / s, widths, path)
            if index.graph_widths is not None:
                seg.graphs = read_graphs(path / s, seg.ptr, index.graph_widths, path)
            index._append(seg)
        if len(index) != meta["scenes"]:
            raise DataError(
                f"{len(index)} scenes in the segments", path=meta_path, field="scenes"
            )
        if meta.get("centroids") is True:
            c = read_array(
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

    def check_retrieval(self, model: nn.Module) -> None:
        """Refuse (DataError) a CLS model other than the one whose vectors the
        index stores (its searches would rank scenes at random); an index
        written before the fingerprint was kept is not checked."""
        if self.retrieval and encoder_id(model) != self.retrieval:
            raise DataError(
                "this index was built with another retrieval (CLS) checkpoint: "
                "use that one, or rebuild it (python -m sga.index build --overwrite)",
                path=self._meta_path,
                field="retrieval",
            )

    def check_encoder(self, encoder: nn.Module) -> None:
        """Refuse (DataError) an alignment encoder other than the one the nodes
        were encoded with (the stored descriptors would mean nothing to its
        matcher)."""
        width = getattr(encoder, "out_dim", self.desc_dim)
        if width != self.desc_dim:
            raise DataError(
                f"the index stores {self.desc_dim}-d node descriptors, this "
                f"alignment encoder makes {width}-d ones: rebuild the index",
                path=self._meta_path,
                field="desc_dim",
            )
        if self.encoder and encoder_id(encoder) != self.encoder:
            raise DataError(
                "this index was built with another alignment encoder: rebuild it "
                "for this checkpoint (python -m sga.index build --overwrite)",
                path=self._meta_path,
                field="encoder",
            )

    def disk_bytes(self) -> int:
        """Bytes of the saved folder (0 before :meth:`save`)."""
        if self.path is None:
            return 0
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())


def _retrieval_id(v: Any, meta_path: Path) -> str:
    """``index.json``'s ``retrieval``: "" (unchecked) or an :func:`encoder_id`."""
    if not (isinstance(v, str) and (v == "" or ENCODER_ID.fullmatch(v))):
        raise DataError(
            "must be empty or the 16 hex digits of encoder_id",
            path=meta_path,
            field="retrieval",
        )
    return v
