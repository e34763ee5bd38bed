"""The maps a :class:`~sga.pipelines.relocalizer.Relocalizer` places frames in:
scene graphs in memory (:class:`GraphMaps`) or a scene index (:class:`IndexMaps`).

P: maps, K: place candidates, Dt: text width, Dc: CLS width.

Both answer the relocaliser's questions: which maps a graph may be in
(:meth:`candidates`, best first, with a score), how many objects a map has
(:meth:`num_nodes`: an empty map is never aligned), a map's graph for the
verification (:meth:`graph`) and, with a checkpoint, the maps' encoded nodes
that the matcher reads (:meth:`encoded`).

- :class:`GraphMaps`: every map's place descriptor is the normalised mean of
  its nodes' L2-normalised SBERT label embeddings, so a frame's objects vote
  for the maps that hold the same kinds of objects; the candidates are an exact
  cosine scan. With a checkpoint the maps are encoded once, at construction.
- :class:`IndexMaps`: a :class:`~sga.index.SceneIndex` built with the
  checkpoint's encoder and with the scenes' graphs (``python -m sga.index
  build``). The candidates are the index's CLS search of the graph's CLS
  descriptor (the retrieval model's, one encoder pass when it shares the
  alignment encoder), or with a `shortlist` of K > ``places``, its CLS
  Top-K reranked by node matching (the paper's weighted rerank, CLS cosine
  times the summed match probability: :func:`sga.index.rerank`); the matcher
  reads the candidates' stored descriptors,
  and the verification their stored graphs, read from disk on demand and kept
  in a cache of at most `cache` graphs. Nothing else is read: the memory does
  not grow with the index beyond its CLS vectors.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph
from sga.data.text import TEXT_DIM
from sga.pipelines.align_candidates import with_text_dim

CACHE = 256  # stored graphs an IndexMaps keeps in memory (least recently used out)
SHORTLIST = 0  # CLS candidates an IndexMaps reranks by matching (0: CLS order)


def index_graphs(
    aligner: Any,
    retrieval: Any,
    graphs: Sequence[SceneGraph],
    names: Sequence[str],
    kind: str = "auto",
    index: Any | None = None,
) -> Any:
    """Scene graphs into a :class:`~sga.index.SceneIndex` (a new one, or added
    to `index`) that serves as a map: their nodes encoded by `aligner`'s
    encoder, their CLS by `retrieval`, and the graphs kept as the matcher reads
    them (text re-embedded to the checkpoint's width where needed)."""
    from sga.index import build_index

    text_dim = aligner.dims[1] or TEXT_DIM
    scenes = [with_text_dim(g, text_dim, n) for g, n in zip(graphs, names, strict=True)]
    return build_index(
        aligner.model,
        [aligner.graph_data(g) for g in scenes],
        retrieval,
        list(names),
        kind=kind,
        index=index,
        scene_graphs=scenes,
    )


def label_descriptor(graph: SceneGraph) -> np.ndarray:
    """The place descriptor `[Dt]` of a graph with 384-d text (module docstring)."""
    t = graph.text.double().numpy()
    t = t / np.clip(np.linalg.norm(t, axis=1, keepdims=True), 1e-12, None)
    d = t.mean(0) if len(t) else np.zeros(t.shape[1])
    return d / max(np.linalg.norm(d), 1e-12)


def _with_kept(
    order: list[int], scores: Any, keep: int | None, k: int
) -> list[tuple[int, float]]:
    """The first `k` of `order` with their `scores` (indexed by map), with
    `keep` in place of the last when it is not among them (the track's map
    stays a candidate)."""
    top = order[:k]
    if keep is not None and keep not in top:
        top = [keep, *top[: k - 1]]
    return [(i, float(scores[i])) for i in top]


class GraphMaps:
    """Scene graphs in memory as the maps (module docstring).

    Args:
        maps: the prior maps.
        names: a name per map (default: each map's ``meta["source"]`` or index).
        aligner: a :class:`sga.Aligner` whose matcher reads the maps' encoded
            nodes, or None (zero-shot).
    """

    def __init__(
        self,
        maps: Sequence[SceneGraph],
        names: Sequence[str] | None = None,
        aligner: Any | None = None,
    ) -> None:
        if not maps:
            raise ValueError("Relocalizer needs at least one map")
        self.names = list(names) if names is not None else [
            str(g.meta.get("source", k)) for k, g in enumerate(maps)
        ]  # fmt: skip
        if len(self.names) != len(maps):
            raise ValueError(f"{len(maps)} maps, {len(self.names)} names")
        self.maps = [with_text_dim(g, TEXT_DIM, n) for g, n in zip(maps, self.names)]
        self.descriptors = np.stack([label_descriptor(g) for g in self.maps])  # [P, Dt]
        self._database = None if aligner is None else aligner.database(self.maps)

    def __len__(self) -> int:
        return len(self.maps)

    def name(self, k: int) -> str:
        return self.names[k]

    def graph(self, k: int) -> SceneGraph:
        return self.maps[k]

    def num_nodes(self, k: int) -> int:
        return self.maps[k].num_nodes

    def candidates(
        self, graph: SceneGraph, k: int, keep: int | None = None
    ) -> list[tuple[int, float]]:
        """The `k` maps of highest descriptor cosine `(map, cosine)`, best first
        (ties in map order); `keep` replaces the last when it is not among them."""
        cos = self.descriptors @ label_descriptor(graph)  # [P]
        order = np.lexsort((np.arange(len(cos)), -cos))
        return _with_kept(order.tolist(), cos, keep, k)

    def query(self, graph: SceneGraph) -> None:
        """Nothing of `graph` is kept from :meth:`candidates`."""
        return None

    def encoded(self, ids: Sequence[int]) -> Any:
        """The maps' encoded nodes (a :class:`~sga.index.Database`; None: zero-shot)."""
        return None if self._database is None else self._database.graphs(
            torch.tensor(list(ids))
        )  # fmt: skip


class IndexMaps:
    """A scene index as the maps (module docstring).

    Args:
        index: a :class:`~sga.index.SceneIndex` that keeps its scenes' graphs,
            built with `aligner`'s encoder.
        aligner: the :class:`sga.Aligner` of the index.
        retrieval: the CLS model (:class:`~sga.models.SceneRetrievalModel`) the
            index's CLS vectors were made with.
        cache: stored graphs kept in memory.
        shortlist: CLS candidates reranked by node matching (module
            docstring; at most ``places``: no rerank, the CLS order).
        allocator: the rerank's allocator (its parameters: the aligner's).

    Raises:
        DataError: an index built with another encoder or CLS model.
        ValueError: an index without graphs, no aligner or no retrieval model.
    """

    def __init__(
        self,
        index: Any,
        aligner: Any,
        retrieval: Any,
        cache: int = CACHE,
        shortlist: int = SHORTLIST,
        allocator: str = "mcf",
    ) -> None:
        if aligner is None or retrieval is None:
            raise ValueError(
                "a scene index as the map needs the alignment checkpoint it was "
                "built with and its retrieval checkpoint"
            )
        if index.graph_widths is None:
            raise DataError(
                "keeps no scene graphs to verify against: build it with "
                "python -m sga.index build",
                path=None if index.path is None else index.path / "index.json",
                field="graphs",
            )
        if not len(index):
            raise ValueError("Relocalizer needs at least one map")
        index.check_encoder(aligner.model.encoder)
        index.check_retrieval(retrieval)
        self.index, self.aligner, self.retrieval = index, aligner, retrieval
        self.cache = max(int(cache), 1)
        self.shortlist, self.allocator = int(shortlist), allocator
        self._graphs: OrderedDict[int, SceneGraph] = OrderedDict()
        # the last graph :meth:`candidates` encoded: (graph, (data, descriptors))
        self._query: tuple[SceneGraph, tuple] | None = None

    def __len__(self) -> int:
        return len(self.index)

    def name(self, k: int) -> str:
        return self.index.names_of([k])[0]

    def num_nodes(self, k: int) -> int:
        return self.index.node_count(k)

    def graph(self, k: int) -> SceneGraph:
        """Stored scene `k`, from the cache or the index (least recently used out)."""
        if k in self._graphs:
            self._graphs.move_to_end(k)
            return self._graphs[k]
        g = self.index.scene_graph(k)
        self._graphs[k] = g
        if len(self._graphs) > self.cache:
            self._graphs.popitem(last=False)
        return g

    def _data(self, graph: SceneGraph) -> Any:
        g = with_text_dim(graph, self.aligner.dims[1] or TEXT_DIM, "frame")
        return self.aligner.graph_data(g)

    @torch.no_grad()
    def cls(self, graph: SceneGraph) -> torch.Tensor:
        """The graph's CLS descriptor `[1, Dc]` (one encoder pass when the
        retrieval model shares the alignment encoder); its graph data and node
        descriptors are kept for the matcher (:meth:`query`)."""
        from sga.index.database import encode_query

        data = self._data(graph)
        desc, cls = encode_query(self.aligner.model, data, self.retrieval)
        self._query = (graph, (data, desc))
        return cls

    def query(self, graph: SceneGraph) -> tuple | None:
        """`(graph data, node descriptors)` of `graph` when :meth:`candidates`
        has just encoded it (:meth:`sga.Aligner.match_many`'s `query`)."""
        if self._query is not None and self._query[0] is graph:
            return self._query[1]
        return None

    def candidates(
        self, graph: SceneGraph, k: int, keep: int | None = None
    ) -> list[tuple[int, float]]:
        """The index's Top-`k` `(scene, score)`, best first: by CLS cosine, or
        with a `shortlist` past `k` by the rerank's score; `keep` replaces the
        last when it is not among them (its CLS cosine, from its stored
        vector). With `k` at most 1, `keep` and no rerank, the answer is
        `keep` alone: its CLS cosine from its stored vector (the search's, to
        float rounding), without a search."""
        if keep is not None and k <= 1 and self.shortlist <= k:
            return [(keep, self._cosine(self.cls(graph), keep))]
        if self.shortlist > k:
            from sga.index import rerank

            res = rerank(
                self.aligner.model,
                self._data(graph),
                self.index,
                "weighted",
                k=self.shortlist,
                retrieval_model=self.retrieval,
                allocator=self.allocator,
                params=self.aligner.allocators.get(self.allocator, {}),
            )
            ids, scores = res["candidates"], res["scores"]
            order = torch.sort(scores, descending=True, stable=True).indices
            ids, scores = ids[order][None], scores[order][None]
            q = None
        else:
            q = self.cls(graph)
            scores, ids = self.index.search(q, k)
        got = dict(zip(ids[0].tolist(), scores[0].tolist(), strict=True))
        if keep is not None and keep not in got:
            got[keep] = self._cosine(self.cls(graph) if q is None else q, keep)
        return _with_kept(ids[0].tolist(), got, keep, k)

    def _cosine(self, q: torch.Tensor, k: int) -> float:
        """CLS cosine of a graph's descriptor `q` `[1, Dc]` and scene `k`'s."""
        v = torch.from_numpy(self.index.vector(k))
        return float(torch.nn.functional.normalize(q, dim=-1)[0] @ v)

    def encoded(self, ids: Sequence[int]) -> Any:
        """The candidates' stored descriptors (a :class:`~sga.index.Database`)."""
        return self.index.graphs(torch.tensor(list(ids)))
