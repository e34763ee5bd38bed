"""A scene-retrieval index on disk: CLS descriptors + the database graphs' nodes.

T: stored scenes, Q: queries, K: candidates, Dc: CLS width, D: node descriptor
width, F: prior-feature width, R: stored nodes of all scenes.

The CLS Top-K filter of the retrieval evaluation (:mod:`sga.index.database`),
grown to archives of 10^5-10^6 scene graphs:

- the CLS vectors are searched by an exact inner-product scan (``kind="flat"``),
  by FAISS's inverted file (``kind="ivf"``: k-means cells, ``nprobe`` cells
  scanned per query) or by FAISS's HNSW graph (``kind="hnsw"``: ``ef_search``
  candidates kept per query); ``"auto"`` takes HNSW from :data:`HNSW_MIN` stored
  scenes on (``bench/bench_index.py`` measured the crossover and the recall);
- the database graphs are stored as encoded nodes (the alignment encoder's
  descriptors, positions and, for a matcher with the zero-shot prior, the prior
  features), memory-mapped, so the rerank stage reads only its K candidates;
  an index built by ``python -m sga.index build`` also keeps the graphs
  themselves (node ids, labels, box sizes, text and visual features), so that
  it can be a relocaliser's map (:class:`sga.Relocalizer`);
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

    index.json               format, widths, kind, nlist, segments, encoder id,
                             the graphs' text / visual widths (or null)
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
    seg-00000/size.npy, text.npy, vl.npy, nodes.json   the scenes' graphs (ids,
                             labels, box sizes, features; :mod:`~sga.index.graphs`)

The package:

- :mod:`~sga.index.format`: the folder's format, parameter ranges, encoder id;
- :mod:`~sga.index.store`: :class:`SceneIndex` (segments, search, save, load);
- :mod:`~sga.index.backends`: FAISS IVF / HNSW built from plain arrays;
- :mod:`~sga.index.files`: the bounded, checked array and segment IO;
- :mod:`~sga.index.graphs`: the scenes' graphs kept beside their nodes, what a
  relocalisation map verifies against (:meth:`SceneIndex.scene_graph`);
- :mod:`~sga.index.database`: graphs encoded in memory (:class:`Database`);
- :mod:`~sga.index.encode`: graphs into an index (:func:`build_index`);
- :mod:`~sga.index.reranking`: the one rerank by node matching (:func:`rerank`);
- :mod:`~sga.index.cli`: ``python -m sga.index``.

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
