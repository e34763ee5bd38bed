"""Encode scene graphs into a :class:`~sga.index.SceneIndex`: nodes with the
alignment encoder, CLS with the retrieval model, a chunk at a time.

T: graphs, Dc: CLS width, D: descriptor width, F: prior-feature width.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch_geometric.data import Data

from sga.data.scene_graph import SceneGraph
from sga.index.database import build_database
from sga.index.format import encoder_id
from sga.index.store import SceneIndex


@torch.no_grad()
def build_index(
    pair_model: nn.Module,
    graphs: Sequence[Data],
    retrieval_model: nn.Module,
    names: Sequence[str] | None = None,
    kind: str = "auto",
    chunk: int = 256,
    index: SceneIndex | None = None,
    scene_graphs: Sequence[SceneGraph] | None = None,
) -> SceneIndex:
    """Encode scene graphs (nodes with the alignment encoder, CLS with the
    retrieval model) `chunk` at a time and add them to `index` (a new one when
    None: widths and encoder id from the models).

    Args:
        pair_model: :class:`~sga.models.PairModel` of the rerank.
        graphs: the scene graphs (PyG ``Data``: :mod:`sga.data.graph`).
        retrieval_model: the CLS model (its encoder may be the pair model's).
        names: a name per graph (default: running numbers).
        kind: search structure of a new index (:data:`KINDS`).
        chunk: graphs encoded per call.
        index: an index to extend.
        scene_graphs: the same scenes as :class:`~sga.data.SceneGraph`, kept in
            the index beside their encoded nodes (:mod:`sga.index.graphs`: what
            a relocalisation map verifies against); None keeps no graphs.
    """
    names = list(names) if names is not None else [str(i) for i in range(len(graphs))]
    if len(names) != len(graphs):
        raise ValueError(f"{len(graphs)} graphs but {len(names)} names")
    if scene_graphs is not None and len(scene_graphs) != len(graphs):
        raise ValueError(f"{len(graphs)} graphs but {len(scene_graphs)} scene graphs")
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
                retrieval=encoder_id(retrieval_model),
            )
        kept = None if scene_graphs is None else scene_graphs[a : a + chunk]
        index.add(db.cls, db.names, db, kept)
    if index is None:
        raise ValueError("no graphs to index")
    return index
