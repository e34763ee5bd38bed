"""Encode scene graphs into a :class:`~sga.index.SceneIndex`: nodes with the
alignment encoder, CLS with the retrieval model, a chunk at a time.

T: graphs, Dc: CLS width, D: descriptor width, F: prior-feature width.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch_geometric.data import Data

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
