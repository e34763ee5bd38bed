"""sga.evaluate_retrieval: Recall@K, batched rerank, the match-all baseline and
the CLI."""

from __future__ import annotations

import json

import pytest
import torch
from torch import Tensor, nn

from sga.allocators import mcf, mnn
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.graph import side_graphs
from sga.data.pair import GraphPair, collate
from sga.data.scene_graph import knn_edges
from sga.data.scene_ids import database_rows, room_of, scene_ids
from sga.index import build_database, match_scores, rerank
from sga.lit import PairModel
from sga.metrics.retrieval import ranks, recall_at_k
from sga.models import DGSAEncoder, LightGlue3D, SceneEmbedding
from sga.models.assignment import dual_softmax_with_dustbin
from sga.models.retrieval_model import SceneRetrievalModel


# -- Recall@K -------------------------------------------------------------------
def test_recall_at_k_hand_computed():
    db = torch.eye(4)  # entries e0..e3
    q = torch.tensor(
        [
            [1.0, 0.5, 0.0, 0.0],  # order e0, e1, ...; target e1 -> rank 1
            [0.0, 0.0, 2.0, 0.0],  # target e2 -> rank 0 (scale does not matter)
            [0.1, 0.2, 0.3, 0.9],  # order e3, e2, e1, e0; target e0 -> rank 3
            [1.0, 0.0, 0.0, 0.0],  # target not in the database -> always a miss
        ]
    )
    target = torch.tensor([1, 2, 0, -1])
    assert ranks(q, db, target).tolist() == [1, 0, 3, 4]
    r = recall_at_k(q, db, target, ks=(1, 2, 3, 4, 10))
    assert r == {1: 0.25, 2: 0.5, 3: 0.5, 4: 0.75, 10: 0.75}


def test_recall_mask_form_takes_the_best_correct_entry_and_ties_are_stable():
    db = torch.eye(3)
    q = torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.2, 1.0]])
    # ties (e0 = e1 for query 0) keep the database order: e1 has rank 1
    assert ranks(q, db, torch.tensor([1, 0])).tolist() == [1, 2]
    correct = torch.tensor([[False, True, True], [True, True, False]])
    assert ranks(q, db, correct).tolist() == [1, 1]
    assert recall_at_k(q, db, correct, ks=(1, 2)) == {1: 0.0, 2: 1.0}


def test_recall_without_queries_or_database():
    assert recall_at_k(torch.zeros(0, 4), torch.eye(4), torch.zeros(0).long()) == {
        1: 0.0,
        5: 0.0,
        10: 0.0,
        20: 0.0,
    }
    empty_db = torch.zeros(0, 4)
    assert ranks(torch.ones(2, 4), empty_db, torch.tensor([-1, -1])).tolist() == [0, 0]
    r = recall_at_k(torch.ones(2, 4), empty_db, torch.tensor([-1, -1]), ks=(1, 5))
    assert r == {1: 0.0, 5: 0.0}  # rank T (= 0 here) is never a hit


def test_scene_ids_by_scan_and_room():
    names = ["scene0000_00", "scene0000_01", "scene0001_00", "scene0000_00"]
    assert room_of("scene0000_01") == "scene0000" and room_of("plain") == "plain"
    assert scene_ids(names).tolist() == [0, 1, 100, 0]
    assert scene_ids(names, "room").tolist() == [0, 0, 1, 0]
    other = scene_ids(["a_1", "a_1", "b"]).tolist()
    assert other[0] == other[1] != other[2] and min(other) >= 2**40
    assert scene_ids(["a_1", "a_2"], "room").tolist() == scene_ids(["a", "a"]).tolist()


def test_database_rows_one_entry_per_scene_represented_by_its_first_scan():
    names = [
        "scene0005_01",  # 0
        "scene0005_00",  # 1  <- room 5's entry (its _00 scan, first holder)
        "scene0007_02",  # 2  <- room 7's entry (smallest scan of the room seen)
        "scene0005_00",  # 3
        "scene0007_03",  # 4
    ]
    scan = scene_ids(names)
    rows, target = database_rows(scan, scene_ids(names, "room"))
    assert rows.tolist() == [1, 2] and target.tolist() == [0, 0, 1, 0, 1]
    rows, target = database_rows(scan, scan)
    assert [names[r] for r in rows.tolist()] == [
        "scene0005_00",
        "scene0005_01",
        "scene0007_02",
        "scene0007_03",
    ]
    assert target.tolist() == [1, 0, 2, 0, 3]


# -- reranking on a hand-made case ------------------------------------------------
class OneHotEncoder(nn.Module):
    """Descriptor = the node's vl feature (a one-hot label)."""

    out_dim = 8

    def forward(self, pos, edge_index, vl=None, text=None, size=None) -> Tensor:  # noqa: ANN001
        return vl


class LabelMatcher(nn.Module):
    """Dual softmax over 10 * label equality, dustbin logit 0."""

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, desc0, desc1, pos0, pos1, mask0, mask1) -> dict:  # noqa: ANN001
        sim = 10.0 * desc0 @ desc1.transpose(1, 2)
        z = torch.zeros(desc0.shape[0])
        return {"log_assignment": dual_softmax_with_dustbin(sim, z, z, mask0, mask1)}


class HistogramCLS(nn.Module):
    """CLS = normalised histogram of labels 0, 1, 3, 4 only (blind to the rest)."""

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def embed_graphs(self, graphs) -> Tensor:  # noqa: ANN001
        h = torch.stack([g["vl"][:, [0, 1, 3, 4]].sum(0) for g in graphs])
        return nn.functional.normalize(h, dim=-1)


def graph(labels: list[int], seed: int = 0) -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(len(labels), 3, generator=g) * 3
    return {
        "pos": pos,
        "vl": nn.functional.one_hot(torch.tensor(labels), 8).float(),
        "text": torch.zeros(len(labels), 2),
        "size": torch.ones(len(labels), 3),
        "edge_index": knn_edges(pos, 2, None),
    }


def test_rerank_picks_the_right_graph_where_cls_alone_is_ambiguous():
    pair_model = PairModel(OneHotEncoder(), LabelMatcher())
    cls_model = HistogramCLS()
    db_graphs = [graph([0, 1, 6, 7]), graph([3, 4, 5]), graph([0, 1, 2, 5])]
    db = build_database(pair_model, db_graphs, cls_model, ["C", "B", "A"])
    query = graph([0, 1, 2], seed=1)  # truly graph 2 ("A")
    q_cls = cls_model.embed_graphs([query])
    # the CLS ties C and A (cos 1) and, with stable order, ranks C first
    assert ranks(q_cls, db.cls, torch.tensor([2])).tolist() == [1]
    for method in ("direct", "weighted"):
        r = rerank(
            pair_model, query, db, method, k=2, retrieval_model=cls_model,
            allocator="mnn", params={"threshold": 0.2},
        )  # fmt: skip
        assert r["candidates"].tolist() == [0, 2]
        assert r["best"] == 2, method
    base = rerank(pair_model, query, db, "baseline", allocator="mnn")
    assert base["best"] == 2 and base["candidates"].tolist() == [0, 1, 2]
    # sum of matched probabilities: 2 matches vs 0 vs 3 (each P close to 1)
    assert base["scores"].tolist() == pytest.approx([2.0, 0.0, 3.0], abs=1e-3)
    # K = 1 keeps only the CLS winner: reranking cannot fix what was filtered out
    r1 = rerank(pair_model, query, db, "weighted", k=1, retrieval_model=cls_model)
    assert r1["best"] == 0 and r1["time_s"] > 0


def test_weighted_score_is_cosine_times_direct_score():
    pair_model = PairModel(OneHotEncoder(), LabelMatcher())
    cls_model = HistogramCLS()
    db_graphs = [graph([0, 3, 5]), graph([1, 4]), graph([0, 1, 4, 2])]
    db = build_database(pair_model, db_graphs, cls_model)
    query = graph([0, 1, 2, 3], seed=2)
    d = rerank(pair_model, query, db, "direct", 3, cls_model, "mnn")
    w = rerank(pair_model, query, db, "weighted", 3, cls_model, "mnn")
    cos = db.cls[d["candidates"]] @ cls_model.embed_graphs([query])[0]
    assert torch.allclose(w["scores"], cos * d["scores"], atol=1e-6)


# -- batching equals the per-pair model -------------------------------------------
@pytest.mark.parametrize("prior", [False, True])
@pytest.mark.parametrize("allocator", ["mnn", "mcf"])
def test_batched_match_scores_equal_one_pair_at_a_time(allocator, prior):
    torch.manual_seed(0)
    enc = DGSAEncoder(heads=2, layers=1, width=16, out_dim=16, vl_dim=8, text_dim=2)
    matcher = LightGlue3D(dim=16, layers=2, heads=2, zero_shot_prior=prior)
    pair_model = PairModel(enc, matcher).eval()
    sizes = [6, 3, 9, 5]  # different sizes: the batch pads
    db_graphs = []
    for i, n in enumerate(sizes):
        g = graph(list(torch.randint(0, 8, (n,)).tolist()), seed=10 + i)
        g["vl"] = g["vl"] + 0.1 * torch.randn_like(g["vl"])
        g["text"] = torch.randn_like(g["text"])
        db_graphs.append(g)
    if prior:  # an empty database has nothing to match, prior or not
        empty = build_database(pair_model, [])
        assert rerank(pair_model, graph([1, 2]), empty, "baseline")["best"] == -1
    db = build_database(pair_model, db_graphs)
    assert (db.feat is not None) == prior
    query = graph([1, 2, 3, 4], seed=3)
    query["text"] = torch.randn_like(query["text"])
    params = (
        {"threshold": 0.0} if allocator == "mnn" else {"tau": 0.0, "c_unmatched": 20.0}
    )
    got = match_scores(
        pair_model, query, db, torch.tensor([2, 0, 3]), allocator, params
    )
    want = []
    for t in (2, 0, 3):
        g = db_graphs[t]
        pair = GraphPair(
            **{f"{k}0": v for k, v in query.items()},
            **{f"{k}1": v for k, v in g.items()},
            matches0=torch.full((4,), -1),
        )
        with torch.no_grad():
            out, dense = pair_model(collate([pair]))
        p = out["log_assignment"].exp()
        pred = (
            mnn(p, 0.0, dense["mask0"], dense["mask1"])
            if allocator == "mnn"
            else mcf(p, dense["pos0"], dense["pos1"], **params)
        )[0]
        want.append(sum(float(p[0, i, j]) for i, j in enumerate(pred) if j >= 0))
    assert got.tolist() == pytest.approx(want, abs=1e-5)
    assert min(want) > 0  # something was matched in every pair


def test_graphs_of_batch_splits_a_pair_batch_back():
    g0s = [graph([0, 1, 2], 0), graph([3, 4], 1)]
    g1s = [graph([0, 1, 5, 6, 7], 2), graph([1, 2, 3], 3)]
    batch = collate(
        [
            GraphPair(
                **{f"{k}0": v for k, v in a.items()},
                **{f"{k}1": v for k, v in b.items()},
                matches0=torch.full((a["pos"].shape[0],), -1),
            )
            for a, b in zip(g0s, g1s)
        ]
    )
    for side, ref in ((0, g0s), (1, g1s)):
        for got, want in zip(side_graphs(batch, side), ref):
            for k in want:
                assert torch.equal(got[k], want[k]), (side, k)


def test_scene_retrieval_model_embeds_loose_graphs_like_a_pair_batch():
    torch.manual_seed(0)
    enc = DGSAEncoder(heads=2, layers=1, width=16, out_dim=16, vl_dim=8, text_dim=2)
    model = SceneRetrievalModel(enc, SceneEmbedding(16, heads=2, layers=1)).eval()
    a, b = graph([0, 1, 2], 0), graph([3, 4, 5, 6], 1)
    batch = collate(
        [
            GraphPair(
                **{f"{k}0": v for k, v in x.items()},
                **{f"{k}1": v for k, v in x.items()},
                matches0=torch.full((x["pos"].shape[0],), -1),
            )
            for x in (a, b)
        ]
    )
    with torch.no_grad():
        loose = model.embed_graphs([a, b])
        paired = model.embed_side(batch, 1)
        single = model.embed_graphs([b])
    assert torch.allclose(loose, paired, atol=1e-6)
    assert torch.allclose(loose[1], single[0], atol=1e-5)  # padding-invariant
    assert torch.allclose(loose.norm(dim=-1), torch.ones(2))


# -- the command line ---------------------------------------------------------------
def test_cli_writes_paper_tables(tmp_path, retrieval_checkpoints):
    from sga.evaluate_retrieval import main

    a, rc = retrieval_checkpoints()
    res = main(
        [
            "--align-ckpt", str(a), "--retrieval-ckpt", str(rc),
            "--names", "Ours H", "--synth-preset", "tiny",
            "--cache-dir", str(tmp_path / "cache"), "--max-queries", "6",
            "--ks", "1", "2", "--out", str(tmp_path / "out"),
        ]
    )  # fmt: skip
    md = (tmp_path / "out" / "retrieval.md").read_text()
    doc = json.loads((tmp_path / "out" / "retrieval.json").read_text())
    assert "Recall@20" in md and "Ours H + Top 2 + weighted rerank" in md
    assert "Ours H + baseline" in md
    r = doc["results"]["Ours H"]
    assert r["queries"] == 6 and r["database"] == 1 and r["level"] == "room"
    assert r["groups"] == ["cross"]  # the paper's Tables 6-7: the medium test set
    methods = [(row["method"], row["k"]) for row in r["rerank"]]
    assert methods == [
        ("baseline", None),
        ("direct", 1),
        ("direct", 2),
        ("weighted", 1),
        ("weighted", 2),
    ]
    # with K = 1 both reranks keep the CLS top-1: their Recall@1 is the CLS one
    rows = {(row["method"], row["k"]): row for row in r["rerank"]}
    assert rows[("direct", 1)]["recall@1"] == pytest.approx(r["recall"]["1"])
    assert rows[("weighted", 1)]["recall@1"] == pytest.approx(r["recall"]["1"])
    assert all(row["ms_per_query"] > 0 for row in r["rerank"])
    assert res["Ours H"]["recall"][20] == 1.0  # the database is smaller than 20
    # one room in the tiny test split: scan level keeps each scan graph
    res = main(
        [
            "--align-ckpt", str(a), "--retrieval-ckpt", str(rc),
            "--synth-preset", "tiny", "--cache-dir", str(tmp_path / "cache"),
            "--level", "scan", "--groups", "self", "--ks", "1", "--no-baseline",
            "--allocator", "mnn", "--out", str(tmp_path / "out2"),
        ]
    )  # fmt: skip
    (scan,) = res.values()
    assert scan["database"] >= 2 and scan["groups"] == ["self"]
    assert [row["method"] for row in scan["rerank"]] == ["direct", "weighted"]
    # at scan level a wrong answer is possible: the command's Recall@1 is the
    # share of frames whose CLS is closest to their own scan's, recomputed here
    # from the CLS model alone (no database, no rerank code)
    from sga.pipelines.aligner import Aligner
    from sga.pipelines.retrieval_eval import collect, load_retrieval_model

    aligner = Aligner.load(a)
    dm = ScanNetSGDataModule(
        task="f2s",
        k=aligner.k,
        max_dist=aligner.max_dist,
        cache_dir=str(tmp_path / "cache"),
        synth_preset="tiny",
    )
    dm.prepare_data()
    dm.setup("test")
    loaders = [
        ld for ld, g in zip(dm.test_dataloader(), dm.group_names("test")) if g == "self"
    ]
    queries, targets, db_graphs, _ = collect(loaders, "scan")
    rm = load_retrieval_model(rc)
    with torch.no_grad():
        sim = rm.embed_graphs(queries) @ rm.embed_graphs(db_graphs).T  # [Q, T]
    top1 = sim.argmax(1)
    want = float((top1 == targets).float().mean())
    assert len(db_graphs) == scan["database"] and len(queries) == scan["queries"]
    assert scan["recall"][1] == pytest.approx(want, abs=1e-9)


def test_an_equal_encoder_is_shared_and_gives_the_same_retrieval():
    import copy

    from sga.pipelines.retrieval_eval import share_encoder

    torch.manual_seed(0)
    enc = DGSAEncoder(heads=2, layers=1, width=16, out_dim=16, vl_dim=8, text_dim=2)
    pair_model = PairModel(enc, LightGlue3D(dim=16, layers=1, heads=2)).eval()
    emb = SceneEmbedding(16, heads=2, layers=1)
    own = SceneRetrievalModel(copy.deepcopy(enc), emb).eval()
    other = SceneRetrievalModel(
        DGSAEncoder(heads=2, layers=1, width=16, out_dim=16, vl_dim=8, text_dim=2),
        emb,
    ).eval()
    assert not share_encoder(pair_model, other)
    db_graphs = [graph([i, (i + 1) % 8, (i + 3) % 8], seed=i) for i in range(5)]
    query = graph([1, 2, 4], seed=9)
    db_own = build_database(pair_model, db_graphs, own)
    r_own = rerank(pair_model, query, db_own, "weighted", 3, own, "mnn")
    assert share_encoder(pair_model, own) and own.encoder is pair_model.encoder
    db_shared = build_database(pair_model, db_graphs, own)
    r_shared = rerank(pair_model, query, db_shared, "weighted", 3, own, "mnn")
    assert torch.allclose(db_own.cls, db_shared.cls, atol=1e-6)
    assert torch.equal(r_own["candidates"], r_shared["candidates"])
    assert torch.allclose(r_own["scores"], r_shared["scores"], atol=1e-6)
