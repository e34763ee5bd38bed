"""sga.lit.RetrievalModule: triplet training, Recall@K validation, init_from, DDP-free
gathering, checkpoints; AlignmentModule.init_from (fine-tuning)."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch

from sga.data.datamodule import ScanNetSGDataModule
from sga.data.scene_ids import scene_ids
from sga.lit import AlignmentModule, RetrievalModule
from sga.lit.callbacks import LossHistory
from sga.losses import AssignmentNLLLoss, TripletLoss
from sga.metrics.retrieval import recall_at_k
from sga.models import DGSAEncoder, LightGlue3D, SceneEmbedding
from sga.pipelines.retrieval_eval import collect, load_retrieval_model

W = 32  # small width keeps the CPU tests quick


def encoder() -> DGSAEncoder:
    return DGSAEncoder(heads=2, layers=1, width=W, out_dim=W, dropout=0.0)


def module(**kwargs) -> RetrievalModule:
    torch.manual_seed(0)
    return RetrievalModule(
        encoder(),
        SceneEmbedding(W, heads=2, layers=1),
        TripletLoss(margin=0.5),
        optimizer=lambda p: torch.optim.AdamW(p, lr=2e-3),
        **kwargs,
    )


def trainer(tmp: Path, **kwargs) -> L.Trainer:
    base = dict(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp),
    )
    return L.Trainer(**{**base, **kwargs})


@pytest.fixture(scope="module")
def dm(tmp_path_factory) -> ScanNetSGDataModule:
    d = ScanNetSGDataModule(
        synth_preset="tiny",
        cache_dir=str(tmp_path_factory.mktemp("retr") / "cache"),
        batch_size=16,
    )
    d.prepare_data()
    d.setup()
    return d


def batch_loss(model: RetrievalModule, batch) -> float:  # noqa: ANN001
    model.eval()
    with torch.no_grad():
        a, p = model(batch)
        out = model.loss(a, p, labels=scene_ids(list(batch.scene1), model.level))
    return float(out["total"].mean())


def test_short_fit_lowers_the_triplet_loss_and_validates(dm, tmp_path):
    model = module()
    # a fixed batch spanning several scans (the loader's first, unshuffled)
    batch = dm.datasets["training"][0].__getitems__(list(range(0, 60, 2)))
    assert len(set(batch.scene1)) >= 3
    before = batch_loss(model, batch)
    model.train()
    hist = LossHistory()
    t = trainer(tmp_path, max_epochs=12, callbacks=[hist], num_sanity_val_steps=0)
    t.fit(model, dm)
    after = batch_loss(model, batch)
    assert after < 0.6 * before, (before, after)
    m = t.callback_metrics
    for k in (1, 5, 10, 20):
        assert 0.0 <= float(m[f"val/recall@{k}"]) <= 1.0
    rooms = {
        s[:9]
        for ds in dm.datasets["validation"]
        for s in ds.cache.batch(range(len(ds))).scene1
    }
    assert float(m["val/database_size"]) == len(rooms)  # one graph per room
    assert float(m["val/loss"]) >= 0.0
    assert len(hist.losses) == 12 * 4


@pytest.mark.parametrize("level", ["scan", "room"])
def test_validation_recall_equals_the_offline_evaluation(dm, tmp_path, level):
    model = module(level=level)
    res = trainer(tmp_path).validate(model, dm, verbose=False)[0]
    queries, target, db_graphs, db_names = collect(dm.val_dataloader(), level)
    assert len(db_graphs) == res["val/database_size"] == (2 if level == "scan" else 1)
    assert len(set(db_names)) == len(db_names) and len(queries) == 24
    model.eval()
    with torch.no_grad():
        q = model.model.embed_graphs(queries)
        db = model.model.embed_graphs(db_graphs)
    want = recall_at_k(q, db, target, (1, 5, 10, 20))
    for k, v in want.items():
        assert res[f"val/recall@{k}"] == pytest.approx(v, abs=1e-6)


def _alignment_checkpoint(dm, tmp: Path) -> tuple[Path, AlignmentModule]:  # noqa: ANN001
    torch.manual_seed(1)
    am = AlignmentModule(
        encoder(), LightGlue3D(dim=W, layers=1, heads=2), AssignmentNLLLoss()
    )
    t = trainer(tmp, max_steps=1, limit_val_batches=0, num_sanity_val_steps=0)
    t.fit(am, dm)
    path = tmp / "align.ckpt"
    t.save_checkpoint(path)
    return path, am


def test_init_from_loads_the_alignment_encoder(dm, tmp_path):
    path, am = _alignment_checkpoint(dm, tmp_path)
    torch.load(path, weights_only=True)  # a plain, weights_only checkpoint
    fresh = module()
    loaded = module(init_from=str(path))
    src = am.model.encoder.state_dict()
    for k, v in loaded.encoder.state_dict().items():
        assert torch.equal(v, src[k]), k
    assert any(
        not torch.equal(v, src[k]) for k, v in fresh.encoder.state_dict().items()
    )
    # the embedding is not touched by init_from
    for k, v in loaded.embedding.state_dict().items():
        assert torch.equal(v, fresh.embedding.state_dict()[k]), k


def test_freeze_encoder_trains_the_embedding_only(dm, tmp_path):
    path, am = _alignment_checkpoint(dm, tmp_path)
    model = module(init_from=str(path), freeze_encoder=True)
    emb0 = {k: v.clone() for k, v in model.embedding.state_dict().items()}
    opt = model.configure_optimizers()
    assert sum(p.numel() for g in opt.param_groups for p in g["params"]) == sum(
        p.numel() for p in model.embedding.parameters()
    )
    trainer(tmp_path, max_steps=3, limit_val_batches=0).fit(model, dm)
    src = am.model.encoder.state_dict()
    for k, v in model.encoder.state_dict().items():
        assert torch.equal(v, src[k]), k
    assert any(
        not torch.equal(v, emb0[k]) for k, v in model.embedding.state_dict().items()
    )


def test_alignment_init_from_fine_tunes_from_a_checkpoint(dm, tmp_path):
    path, am = _alignment_checkpoint(dm, tmp_path)
    torch.manual_seed(5)
    ft = AlignmentModule(
        encoder(),
        LightGlue3D(dim=W, layers=1, heads=2),
        AssignmentNLLLoss(),
        init_from=str(path),
    )
    src = am.model.state_dict()
    assert ft.model.state_dict().keys() == src.keys()
    for k, v in ft.model.state_dict().items():
        assert torch.equal(v, src[k]), k
    assert ft.hparams["init_from"] == str(path)
    with pytest.raises(RuntimeError):  # strict: another architecture is refused
        AlignmentModule(
            encoder(),
            LightGlue3D(dim=W, layers=2, heads=2),
            AssignmentNLLLoss(),
            init_from=str(path),
        )


def test_checkpoint_is_weights_only_and_reloads_as_a_plain_model(
    dm, tmp_path, monkeypatch
):
    from sga.fit import main

    monkeypatch.setenv("SGA_CACHE_DIR", str(Path(dm.cache_dir)))
    cli = main(
        [
            "fit",
            "--config", "retrieval.yaml",
            "--model.init_args.encoder.init_args.width=32",
            "--model.init_args.encoder.init_args.out_dim=32",
            "--model.init_args.encoder.init_args.layers=1",
            "--model.init_args.embedding.init_args.dim=32",
            "--model.init_args.embedding.init_args.layers=1",
            "--trainer.max_epochs=1",
            "--trainer.limit_train_batches=2",
            "--trainer.logger=false",
            "--trainer.accelerator=cpu",
            "--trainer.devices=1",
            "--data.synth_preset=tiny",
            "--data.batch_size=8",
            f"--data.cache_dir={dm.cache_dir}",
            f"--trainer.default_root_dir={tmp_path}",
        ]
    )  # fmt: skip
    assert "val/recall@1" in cli.trainer.callback_metrics
    last = next(tmp_path.rglob("last.ckpt"))
    ckpt = torch.load(last, weights_only=True)
    cfg = ckpt["sga_retrieval_config"]
    assert cfg["data"]["vl_dim"] == 256 and cfg["level"] == "room"
    plain = load_retrieval_model(last)
    batch = dm.datasets["validation"][0].__getitems__([0, 1, 2])
    cli.model.eval()
    with torch.no_grad():
        want = cli.model.model.embed_side(batch, 1)
        got = plain.embed_side(batch, 1)
    assert torch.allclose(got, want, atol=1e-6)
