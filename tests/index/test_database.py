"""The in-memory database (what a scene index stores and reranks with) encodes
and matches graphs as the aligner does, missing modalities included."""

from __future__ import annotations

import pytest
import torch

from _pairs import tiny_graph
from sga.index.database import build_database, match_scores
from sga.pipelines.aligner import Aligner


@pytest.mark.parametrize("vl0, vl1", [(1, 1), (0, 0), (1, 0), (0, 1)])
def test_the_index_path_scores_a_pair_as_the_aligner_does(vl0, vl1):
    """A graph without VL features (a robot's, say) is read as missing them by
    the demo encoder (``learn_missing``) and by the prior, in both paths."""
    torch.manual_seed(0)
    al = Aligner.from_config("demo.yaml", vl_dim=16, text_dim=8)
    assert al.model.learn_missing
    a, b = tiny_graph(5, 0, bool(vl0), 16, 8), tiny_graph(9, 1, bool(vl1), 16, 8)
    params = {"threshold": 0.0}  # untrained: low scores
    db = build_database(
        al.model, [al.graph_data(b), al.graph_data(tiny_graph(4, 2, 1, 16, 8))]
    )
    got = match_scores(al.model, al.graph_data(a), db, torch.tensor([0]), "mnn", params)
    out = al.match(a, b, "mnn", **params)
    p, m = out["scores"][:-1, :-1], out["matches0"]
    want = sum(float(p[i, j]) for i, j in enumerate(m.tolist()) if j >= 0)
    assert want > 0
    assert float(got[0]) == pytest.approx(want, abs=1e-5)


def test_the_cls_reads_a_missing_modality_as_missing():
    """A graph without VL gets the same CLS loose (an index's query) as in a
    pair batch, and not that of its zero-filled features read as present."""
    from sga.data.graph import batch_graphs
    from sga.data.pair import collate
    from sga.models import DGSAEncoder, SceneEmbedding
    from sga.models.retrieval_model import SceneRetrievalModel

    torch.manual_seed(0)
    enc = DGSAEncoder(
        heads=2, layers=1, width=16, out_dim=16, vl_dim=16, text_dim=8,
        learn_missing=True,
    )  # fmt: skip
    model = SceneRetrievalModel(enc, SceneEmbedding(16, heads=2, layers=1)).eval()
    al = Aligner.from_config("demo.yaml", vl_dim=16, text_dim=8)
    a, b = tiny_graph(5, 0, False, 16, 8), tiny_graph(6, 1, True, 16, 8)
    data = al.graph_data(a)
    assert not data["vl_mask"].any()
    with torch.no_grad():
        loose = model.embed_graphs([data, al.graph_data(b)])
        paired = model.embed_side(collate([al.pair(a, b)]), 0)
        flat = batch_graphs([data])
        as_present = model(
            flat["pos"], flat["edge_index"], flat["batch"], flat["ptr"],
            vl=flat["vl"], text=flat["text"], size=flat["size"],
        )  # fmt: skip
    torch.testing.assert_close(loose[:1], paired, atol=1e-5, rtol=0)
    assert (loose[0] - as_present[0]).abs().max() > 1e-3
