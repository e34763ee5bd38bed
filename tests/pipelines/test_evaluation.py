"""`python -m sga.evaluate`: paper-format tables from checkpoints and baselines."""

from __future__ import annotations

import json

import pytest
import torch

from sga.data.datamodule import ScanNetSGDataModule
from sga.data.pair import dense_batch
from sga.evaluate import main as evaluate
from sga.fit import main as fit
from sga.metrics import EMPTY, MatchingMetrics
from sga.models.baselines import run_baseline
from sga.pipelines.matching_eval import overlap_bins, size_bins
from sga.report.tables import matching_tables_markdown as markdown

SMALL = [
    "--model.init_args.encoder.init_args.width=64",
    "--model.init_args.encoder.init_args.out_dim=64",
]


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    mp = pytest.MonkeyPatch()
    mp.setenv("SGA_CACHE_DIR", str(d / "cache"))  # for the tests using this fixture
    fit(
        [
            "fit",
            "--config",
            "f2s/l_dgsa_mnn.yaml",
            *SMALL,
            "--trainer.max_epochs=1",
            "--trainer.limit_train_batches=2",
            "--trainer.limit_val_batches=1",
            "--trainer.logger=false",
            "--data.synth_preset=tiny",
            "--data.batch_size=4",
            f"--trainer.default_root_dir={d / 'run'}",
        ]
    )
    yield d, next((d / "run").rglob("last.ckpt"))
    mp.undo()


def test_markdown_marks_the_best_value_per_column():
    res = {
        "cross": {
            "A": {
                "metrics": {
                    "accuracy": 0.5,
                    "precision": 0.9,
                    "recall": 0.2,
                    "f1": 0.3,
                    "ms_per_pair": 1.0,
                }
            },
            "B": {
                "metrics": {
                    "accuracy": 0.7,
                    "precision": 0.4,
                    "recall": 0.2,
                    "f1": 0.6,
                    "ms_per_pair": 2.0,
                }
            },
        }
    }
    md = markdown(res)
    assert "Cross Scan" in md
    assert "| A | 0.500 | **0.900** | **0.200** | 0.300 | 1.00 |" in md
    assert "| B | **0.700** | 0.400 | **0.200** | **0.600** | 2.00 |" in md


def test_many_to_one_table_lists_only_groups_with_such_nodes():
    from sga.report.tables import m2o_markdown

    res = {
        "self": {
            "A": {"metrics": {"m2o_recall": 0.25, "m2o_f1": 0.4, "m2o_n_samples": 3}}
        },
        "subscan": {
            "A": {"metrics": {"m2o_recall": 1.0, "m2o_f1": 1.0, "m2o_n_samples": 0}}
        },
    }
    md = m2o_markdown(res)
    assert "| self | A | 0.250 | 0.400 | 3 |" in md and "subscan" not in md
    assert m2o_markdown({"subscan": res["subscan"]}) == ""


def test_size_bins_average_per_sample_f1_by_frame_size():
    ps = {"n0": [2, 2, 3, 5, 4, 12, 9], "f1": [1.0, 0.5, 0.2, 0.4, 0.6, 0.1, 0.3]}
    bins = size_bins(ps)
    assert [b["nodes"] for b in bins] == ["≤2", "3", "4-5", "6-8", "9+"]
    assert [b["samples"] for b in bins] == [2, 1, 2, 0, 2]
    got = [b["f1"] for b in bins]
    assert got[:3] == pytest.approx([0.75, 0.2, 0.5]) and got[4] == pytest.approx(0.2)
    assert got[3] != got[3]  # NaN: no sample of 6-8 nodes


def test_overlap_bins_score_empty_samples_by_convention():
    """Two samples per bin 0.0-0.1 (one empty) and 0.9-1.0; F1 of the empty one
    is left out, 1 or 0; accuracy never changes."""
    ps = {
        "overlap": [0.05, 0.02, 0.95, 1.0],
        "f1": [0.4, float("nan"), 0.8, 0.6],
        "accuracy": [0.5, 1.0, 0.9, 0.7],
        "blank": [False, True, False, False],
    }
    for empty, low in (("skip", 0.4), ("one", 0.7), ("zero", 0.2)):
        bins = overlap_bins(ps, empty)
        assert len(bins) == 10 and bins[0]["overlap"] == "0.0-0.1"
        assert (bins[0]["samples"], bins[0]["blank"]) == (2, 1)
        assert bins[0]["f1"] == pytest.approx(low)
        assert bins[0]["accuracy"] == pytest.approx(0.75)
        assert bins[9]["f1"] == pytest.approx(0.7) and bins[9]["samples"] == 2
        assert bins[5]["samples"] == 0 and bins[5]["f1"] != bins[5]["f1"]  # NaN
    with pytest.raises(ValueError, match="empty must be one of"):
        overlap_bins(ps, "none")


def test_evaluate_writes_tables_for_checkpoint_and_baselines(tiny_ckpt):
    d, ckpt = tiny_ckpt
    out = d / "out"
    summary = evaluate(
        [
            "--ckpt",
            str(ckpt),
            "--name",
            "Ours tiny",
            "--data-root",
            str(d / "cache" / "synth-tiny-seed0"),
            "--baselines",
            "vlm",
            "vlm_bert",
            "roman",
            "--tune-trials",
            "3",
            "--max-pairs",
            "24",
            "--out",
            str(out),
        ]
    )
    assert set(summary) == {"self", "cross", "open_vocab"}
    methods = set(summary["cross"])
    assert {"VLM CosSim", "VLM+Bert CosSim", "ROMAN-style"} <= methods
    assert {"Ours tiny + MCF", "Ours tiny + MNN"} <= methods  # --name
    for m in summary["cross"].values():
        assert 0.0 <= m["f1"] <= 1.0 and m["ms_per_pair"] > 0
    # the reported numbers are the metrics of the predictions, recomputed here
    # independently for a baseline at its reported (tuned) threshold
    doc = json.loads((out / "results.json").read_text())
    dm = ScanNetSGDataModule(
        root=str(d / "cache" / "synth-tiny-seed0"), task="f2s", max_eval_pairs=24
    )
    dm.prepare_data()
    dm.setup("test")
    thr = doc["thresholds"]["vlm_bert"]
    assert doc["empty"] == "skip"
    for group, loader in zip(dm.group_names("test"), dm.test_dataloader()):
        metric = {e: MatchingMetrics(empty=e) for e in EMPTY}
        for batch in loader:
            dense = dense_batch(batch)
            pred = run_baseline("vlm_bert", dense, threshold=thr)
            for m in metric.values():
                m.update(pred, dense["matches0"], dense["mask0"])
        want = {k: float(v) for k, v in metric["skip"].compute().items()}
        got = doc["results"][group]["VLM+Bert CosSim"]
        for k in ("accuracy", "precision", "recall", "f1"):
            assert got[k] == pytest.approx(want[k], abs=1e-6), (group, k)
        for e, m in metric.items():  # the F1 under every convention, beside
            assert got[f"f1_{e}"] == pytest.approx(float(m.compute()["f1"]), abs=1e-6)
        assert got["n_blank"] == want["n_samples"] - want["n_scored"]
    doc = json.loads((out / "results.json").read_text())
    assert doc["results"]["self"].keys() == summary["self"].keys()
    assert "**" in (out / "results.md").read_text()
    assert (out / "studies" / "optuna.db").exists()
    assert set(doc["allocator_params"][next(iter(doc["models"]))]) == {"mnn", "mcf"}
    assert (out / "radar.png").exists()
    radar = doc["radar"]  # the stated scales fit the learned rows drawn
    assert radar["group"] == "cross"
    for name, row in doc["results"]["cross"].items():
        if name.rsplit(" + ", 1)[0] in doc["models"]:
            lo, hi = radar["scales"]["ms_per_pair"]
            assert lo <= row["ms_per_pair"] <= hi
    by_size = doc["f1_by_frame_size"]["self"]
    assert by_size.keys() == summary["self"].keys()
    assert "F1 by frame size" in (out / "results.md").read_text()
    assert "F1 by convention" in (out / "results.md").read_text()


def test_evaluate_without_vl_needs_a_model_that_reads_it_absent(
    tiny_ckpt, tiny_checkpoint, capsys
):
    d, ckpt = tiny_ckpt
    root = str(d / "cache" / "synth-tiny-seed0")
    common = ["--data-root", root, "--tune-trials", "0", "--max-pairs", "8"]
    with pytest.raises(SystemExit) as exc:
        evaluate(["--ckpt", str(ckpt), *common, "--without", "vl", "--out", str(d)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "modality dropout" in err and str(ckpt) in err
    missing = tiny_checkpoint("missing.ckpt", learn_missing=True)
    out = d / "novl"
    summary = evaluate(
        ["--ckpt", str(missing), *common, "--without", "vl", "--out", str(out)]
    )
    doc = json.loads((out / "results.json").read_text())
    assert doc["without"] == ["vl"]
    assert doc["skipped_baselines"] == ["vlm", "vlm_bert", "roman"]
    assert set(summary["cross"]) == {"Bert CosSim", "missing + MNN", "missing + MCF"}
    assert "features removed from both graphs: vl" in (out / "results.md").read_text()
    # without VL, a VL-reading baseline would see only zeros: the removal is real
    dm = ScanNetSGDataModule(root=root, task="f2s", max_eval_pairs=8)
    dm.prepare_data()
    dm.setup("test")
    from sga.pipelines.matching_eval import _Without

    batch = next(iter(_Without(dm.test_dataloader()[0], ["vl"])))
    assert not batch.vl0.any() and not batch.vl_mask1.any() and batch.text0.any()


def test_paper_protocol_keeps_the_checkpoints_allocators_tuned_tunes_them(tiny_ckpt):
    import optuna

    from sga.allocators.dispatch import DEFAULT_PARAMS

    d, ckpt = tiny_ckpt
    root = str(d / "cache" / "synth-tiny-seed0")
    common = ["--ckpt", str(ckpt), "--data-root", root, "--baselines", "bert"]
    common += ["--tune-trials", "3", "--max-pairs", "8"]
    docs = {}
    for protocol in ("paper", "tuned"):
        out = d / f"protocol_{protocol}"
        argv = [*common, "--out", str(out)]
        evaluate(argv if protocol == "paper" else [*argv, "--protocol", "tuned"])
        docs[protocol] = json.loads((out / "results.json").read_text())
        studies = {
            s.study_name
            for s in optuna.get_all_study_summaries(
                f"sqlite:///{out}/studies/optuna.db"
            )
        }
        (name,) = docs[protocol]["models"]
        assert docs[protocol]["protocol"] == protocol
        assert f"protocol: {protocol}" in (out / "results.md").read_text()
        # the baselines are tuned under both protocols, our allocators only under
        # "tuned"
        # (the F1 convention is part of a study's name: never reused across)
        assert "baseline-bert-empty-skip" in studies
        tuned = {s for s in studies if s.startswith(f"{name}-empty-skip-from-")}
        assert len(tuned) == (2 if protocol == "tuned" else 0)  # mnn and mcf
        docs[protocol]["studies"] = sorted(tuned)
    # paper: the checkpoint's own values, those its fit chose on validation
    # (tune_allocators, from the L config's MNN 0.1 and the appendix's MCF values)
    stored = torch.load(ckpt, weights_only=True)["sga_model_config"]["allocators"]
    assert docs["paper"]["allocator_params"][name] == {
        "mnn": stored["mnn"],
        "mcf": stored["mcf"],
    }
    assert set(stored["mcf"]) == set(DEFAULT_PARAMS["mcf"])
    # tuned: the search starts from those values (its first trial), so its choice
    # is never worse on validation than the checkpoint's own
    out = d / "protocol_tuned"
    for alloc, study_name in zip(("mcf", "mnn"), docs["tuned"]["studies"]):
        assert study_name.endswith(f"-{alloc}")
        study = optuna.load_study(
            study_name=study_name, storage=f"sqlite:///{out}/studies/optuna.db"
        )
        first = study.trials[0].params
        assert first == pytest.approx({k: stored[alloc][k] for k in first})
        assert study.best_value >= study.trials[0].value


def test_tuned_protocol_needs_trials():
    from sga.pipelines.matching_eval import run_evaluation

    with pytest.raises(SystemExit):  # a --name per --ckpt
        evaluate(["--ckpt", "a.ckpt", "--name", "A", "--name", "B"])
    with pytest.raises(ValueError, match="names"):
        run_evaluation(["a.ckpt"], names=["A", "B"])

    with pytest.raises(ValueError, match="tune_trials"):
        run_evaluation([], protocol="tuned", tune_trials=0)
    with pytest.raises(ValueError, match="protocol"):
        run_evaluation([], protocol="best")


@pytest.mark.slow  # the default suite is near its 8-minute budget
def test_an_sgreg_style_checkpoint_is_a_row_beside_ours(tiny_ckpt, tmp_path):
    """The SG-Reg-style baseline (T-GNN text + box encoder, optimal-transport head)
    is evaluated like any checkpoint: its rows appear beside ours."""
    import torch

    from sga.pipelines.aligner import Aligner

    d, ckpt = tiny_ckpt
    cfg = {
        "encoder": {
            "class_path": "sga.models.TGNNEncoder",
            "init_args": {
                "heads": 2,
                "layers": 1,
                "width": 16,
                "out_dim": 16,
                "use_vl": False,
            },  # fmt: skip
        },
        "matcher": {
            "class_path": "sga.models.OptimalTransportMatcher",
            "init_args": {"iters": 20},
        },
        # an untrained optimal-transport head scores about 1 / (N + 1): a low
        # threshold gives it matches, so its F1 below is not a trivial 0
        "allocators": {"mnn": {"threshold": 0.02}},
        "data": {"vl_dim": 256, "text_dim": 384},
    }
    al = Aligner.from_model_config({"init_args": cfg}, cfg["data"])
    sgreg = tmp_path / "sgreg.ckpt"
    state = {f"model.{k}": v for k, v in al.model.state_dict().items()}
    torch.save({"state_dict": state, "sga_model_config": cfg}, sgreg)
    root = str(d / "cache" / "synth-tiny-seed0")
    summary = evaluate(
        ["--ckpt", str(ckpt), "--ckpt", str(sgreg), "--data-root", root,
         "--baselines", "bert", "--tune-trials", "0", "--max-pairs", "8",
         "--allocators", "mnn", "--out", str(tmp_path / "o")]
    )  # fmt: skip
    rows = set(summary["cross"])
    assert {"sgreg + MNN", "Bert CosSim"} <= rows and len(rows) == 3
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    n_params = sum(p.numel() for p in Aligner.load(sgreg).model.parameters())
    assert doc["models"]["sgreg"]["params_m"] == pytest.approx(n_params / 1e6, abs=0.01)
    # its row is its own matches: the checkpoint loaded as an Aligner, pair by
    # pair, MNN at the checkpoint's 0.02, scored by MatchingMetrics, gives the F1
    # of the table
    from sga.data.pair import graphs_from_pair

    aligner = Aligner.load(sgreg)
    dm = ScanNetSGDataModule(root=root, task="f2s", max_eval_pairs=8)
    dm.prepare_data()
    dm.setup("test")
    (loader,) = [ld for ld in dm.test_dataloader() if ld.dataset.name == "cross"]
    metric = MatchingMetrics()
    for i in range(len(loader.dataset)):
        g0, g1, gt0 = graphs_from_pair(loader.dataset[i])
        pred = aligner.match(g0, g1, allocator="mnn")["matches0"]
        metric.update(pred[None], gt0[None], torch.ones(1, len(gt0), dtype=torch.bool))
    want = float(metric.compute()["f1"])
    assert summary["cross"]["sgreg + MNN"]["f1"] == pytest.approx(want, abs=1e-6)
    assert 0.0 < want < 1.0  # a score that can be wrong either way
    assert want != summary["cross"]["Bert CosSim"]["f1"]  # a row of its own
    assert "sgreg + MNN" in (tmp_path / "o" / "results.md").read_text()


def test_a_checkpoint_trained_on_other_edges_is_scored_on_its_own(tiny_checkpoint):
    """A model trained with --data.k/--data.max_dist other than the data's gets
    its batches' edges rebuilt with its own values."""
    import numpy as np
    import torch

    from sga.data.pair import collate, to_graph_pair
    from sga.data.scene_graph import SceneGraph
    from sga.pipelines.aligner import Aligner
    from sga.pipelines.matching_eval import model_methods

    rng = np.random.default_rng(0)

    def graph(n: int) -> SceneGraph:
        return SceneGraph(
            [str(i) for i in range(n)],
            ["chair"] * n,
            rng.uniform(0, 4, size=(n, 3)),
            rng.normal(size=(n, 256)),
            rng.normal(size=(n, 384)),
            size=rng.uniform(0.2, 1.0, size=(n, 3)),
        )

    g0, g1 = graph(8), graph(10)
    m = torch.tensor([0, 1, 2, -1, 4, 5, -1, 7])
    aligner = Aligner.load(tiny_checkpoint())
    aligner.k, aligner.max_dist = 2, 1.5  # as if trained with these
    default = collate([to_graph_pair(g0, g1, m)])  # the data's k = 4, 3 m
    own = collate([to_graph_pair(g0, g1, m, k=2, max_dist=1.5)])
    assert not torch.equal(default.edge_index0, own.edge_index0)
    calls = []
    model = aligner.model
    real_forward = model.forward

    def spy(batch):
        calls.append(batch.edge_index0.clone())
        return real_forward(batch)

    model.forward = spy
    run = model_methods(aligner, "x", ["mnn"], data_edges=(4, 3.0))["x + MNN"]
    got = run(default, dense_batch(default))
    want = model_methods(aligner, "x", ["mnn"], data_edges=(2, 1.5))["x + MNN"](
        own, dense_batch(own)
    )
    assert torch.equal(calls[0], own.edge_index0) and torch.equal(got, want)
