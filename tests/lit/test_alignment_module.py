"""AlignmentModule: its allocators are configuration, validated, run on every
validation batch (or chosen on validation, ``tune_allocators``), logged per
(allocator, group) and stored in the checkpoint."""

from __future__ import annotations

from collections import defaultdict

import lightning as L
import pytest
import torch

from sga.allocators import allocate, allocator_params
from sga.allocators.dispatch import DEFAULT_PARAMS
from sga.data.datamodule import ScanNetSGDataModule
from sga.lit import AlignmentModule
from sga.losses import AssignmentNLLLoss
from sga.metrics import MatchingMetrics
from sga.models import DGSAEncoder, LightGlue3D
from sga.pipelines.aligner import Aligner

ALLOCATORS = {"mcf": {"tau": 0.25, "c_unmatched": 10.0}, "mnn": {"threshold": 0.0}}


def test_allocator_params_complete_defaults_keep_order_and_refuse_bad_entries():
    got = allocator_params({"mcf": None, "mnn": {"threshold": 0.1}})
    assert list(got) == ["mcf", "mnn"]
    assert got["mcf"] == DEFAULT_PARAMS["mcf"]
    assert got["mnn"] == {"threshold": 0.1}
    assert allocator_params(None) == {"mnn": DEFAULT_PARAMS["mnn"]}
    for bad, msg in (
        ({"greedy": {}}, "unknown allocator 'greedy'"),
        ({"mnn": {"thresh": 0.1}}, "unknown parameter 'thresh'"),
        ({"mcf": {"tau": "0.3"}}, "allocators.mcf.tau must be a finite number"),
        ({"mcf": {"tau": float("nan")}}, "finite number"),
        ({"mnn": {"threshold": True}}, "finite number"),
        ({}, "non-empty mapping"),
        ({"mnn": [0.1]}, "must be a mapping"),
    ):
        with pytest.raises(ValueError, match=msg):
            allocator_params(bad)


ENCODER = {"vl_dim": 16, "text_dim": 8, "width": 16, "out_dim": 16, "heads": 2}
MATCHER = {"dim": 16, "layers": 1, "heads": 2}


def _module(tune_allocators: int = 0, allocators: dict = ALLOCATORS) -> AlignmentModule:
    torch.manual_seed(0)
    m = AlignmentModule(
        DGSAEncoder(**ENCODER, layers=1),
        LightGlue3D(**MATCHER),
        AssignmentNLLLoss(),
        allocators=allocators,
        tune_allocators=tune_allocators,
    )
    # what LightningCLI leaves in the hyper-parameters: the plain config
    m.hparams["encoder"] = {
        "class_path": "sga.models.DGSAEncoder",
        "init_args": {**ENCODER, "layers": 1},
    }
    m.hparams["matcher"] = {
        "class_path": "sga.models.LightGlue3D",
        "init_args": MATCHER,
    }
    return m


def _validate(
    tmp_path_factory, root, model: AlignmentModule, fit_steps: int = 0
) -> tuple:
    dm = ScanNetSGDataModule(
        root=str(root),
        cache_dir=str(tmp_path_factory.mktemp("am") / "cache"),
        batch_size=8,
        max_eval_pairs=16,
        vl_dim=16,
        text_dim=8,
    )
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path_factory.mktemp("am_run")),
        max_steps=fit_steps,
        num_sanity_val_steps=0,
    )
    if fit_steps:  # a few steps: scores with some signal
        trainer.fit(model, datamodule=dm)
    trainer.validate(model, datamodule=dm, verbose=False)
    return dm, model, trainer


@pytest.fixture(scope="module")
def validated(tmp_path_factory, fake_root_shared):
    return _validate(tmp_path_factory, fake_root_shared, _module())


def _reference(model: AlignmentModule, dm, allocators: dict) -> dict:
    """`(allocator, group) -> MatchingMetrics` of the same forward, each allocator
    called directly with `allocators`' parameters."""
    ref: dict[tuple[str, str], MatchingMetrics] = defaultdict(MatchingMetrics)
    model.eval()
    groups = dm.group_names("validation")
    with torch.no_grad():
        for group, loader in zip(groups, dm.val_dataloader(), strict=True):
            for batch in loader:
                out, dense = model(batch)
                scores = out["log_assignment"].exp()
                for name, params in allocators.items():
                    pred = allocate(
                        name,
                        scores,
                        dense["pos0"],
                        dense["pos1"],
                        dense["mask0"],
                        dense["mask1"],
                        **params,
                    )
                    for key in ((name, group), (name, "pooled")):
                        ref[key].update(pred, dense["matches0"], dense["mask0"])
    return ref


def test_each_configured_allocator_is_logged_with_its_own_matches(validated):
    dm, model, trainer = validated
    logged = trainer.callback_metrics
    groups = dm.group_names("validation")
    ref = _reference(model, dm, ALLOCATORS)
    f1 = defaultdict(list)
    for (name, group), m in ref.items():
        if group == "pooled":
            continue
        want = m.compute()
        prefix = f"val/{group}" if name == "mcf" else f"val/{name}/{group}"
        for k in ("accuracy", "precision", "recall", "f1"):
            torch.testing.assert_close(logged[f"{prefix}/{k}"], want[k].float())
        f1[name].append(want["f1"].float())
    # the first allocator (MCF) is the primary one: `val/f1` is its mean F1
    torch.testing.assert_close(logged["val/f1"], torch.stack(f1["mcf"]).mean())
    torch.testing.assert_close(logged["val/mnn/f1"], torch.stack(f1["mnn"]).mean())
    assert "val/mcf/f1" not in logged
    # the two allocators really differ on this data (else the test proves little)
    assert any(
        not torch.equal(
            ref[("mcf", g)].compute()["f1"], ref[("mnn", g)].compute()["f1"]
        )
        for g in groups
    )


def test_checkpoint_carries_the_allocators_to_the_aligner(validated, tmp_path):
    _, model, trainer = validated
    path = tmp_path / "m.ckpt"
    trainer.save_checkpoint(path)
    aligner = Aligner.load(path)
    assert aligner.allocators["mcf"]["tau"] == 0.25
    assert aligner.mnn_threshold == 0.0
    # the full parameter set, defaults included, travels with the model
    assert aligner.allocators["mcf"]["c_unmatched"] == 10.0
    assert aligner.allocators["mcf"]["lam"] == DEFAULT_PARAMS["mcf"]["lam"]
    doc = torch.load(path, weights_only=True)
    assert doc["sga_model_config"]["allocators"] == model.allocators


def test_format_2_checkpoints_read_their_mnn_threshold(tiny_checkpoint):
    path = tiny_checkpoint()
    doc = torch.load(path, weights_only=True)
    cfg = doc["sga_model_config"]
    cfg.pop("allocators")
    cfg["mnn_threshold"] = 0.3  # what format 2 stored
    torch.save(doc, path)
    aligner = Aligner.load(path)
    assert aligner.mnn_threshold == 0.3
    assert aligner.allocators["mcf"] == DEFAULT_PARAMS["mcf"]


def test_modality_dropout_needs_learn_missing_and_trains_the_missing_vectors(
    validated,
):
    dm = validated[0]
    with pytest.raises(ValueError, match="learn_missing"):
        AlignmentModule(
            DGSAEncoder(**ENCODER, layers=1),
            LightGlue3D(**MATCHER),
            AssignmentNLLLoss(),
            modality_dropout={"vl": 0.5},
        )
    with pytest.raises(ValueError, match="the encoder has none"):
        AlignmentModule(
            DGSAEncoder(**ENCODER, layers=1, use_vl=False, learn_missing=True),
            LightGlue3D(**MATCHER),
            AssignmentNLLLoss(),
            modality_dropout={"vl": 0.5},
        )
    torch.manual_seed(0)
    enc = DGSAEncoder(**ENCODER, layers=1, learn_missing=True)
    model = AlignmentModule(
        enc,
        LightGlue3D(**MATCHER, zero_shot_prior=True),
        AssignmentNLLLoss(),
        modality_dropout={"vl": 1.0},  # every pair loses its VL features
    )
    batch = next(iter(dm.val_dataloader()[0]))
    # called without a Trainer: Lightning warns that the step's logs go nowhere
    with pytest.warns(UserWarning, match="reference is not registered"):
        loss = model.training_step(batch, 0)
    assert torch.isfinite(loss)
    loss.backward()
    assert enc.missing_vl.grad.abs().sum() > 0  # the stand-in took part
    # text was never dropped: its stand-in took part (DDP needs every parameter
    # used) but got no gradient
    assert enc.missing_text.grad is not None and not enc.missing_text.grad.any()
    assert not batch.vl_mask0.any() and not batch.vl_mask1.any()


def test_init_from_a_model_trained_without_dropout(tiny_checkpoint):
    ckpt = tiny_checkpoint()  # DGSA heads 2, 1 layer, width 32; no learn_missing
    kw = {"heads": 2, "layers": 1, "width": 32, "out_dim": 32}
    m = AlignmentModule(
        DGSAEncoder(**kw, learn_missing=True),
        LightGlue3D(dim=32, layers=1, heads=2),
        AssignmentNLLLoss(),
        init_from=str(ckpt),
        modality_dropout={"vl": 0.3},
    )
    assert m.model.encoder.missing_vl is not None
    with pytest.raises(RuntimeError, match="missing"):
        AlignmentModule(
            DGSAEncoder(**kw, learn_missing=True),
            LightGlue3D(dim=32, layers=2, heads=2),  # a layer the checkpoint lacks
            AssignmentNLLLoss(),
            init_from=str(ckpt),
        )


def test_a_loss_that_cannot_train_the_dustbins_needs_them_fixed():
    """InfoNCE alone gives CosineMatcher's dustbins no gradient: refused at
    construction when they are learnable (DDP would stop on them mid-fit)."""
    from sga.losses import InfoNCELoss
    from sga.models import CosineMatcher

    enc = DGSAEncoder(**ENCODER, layers=1)
    dim = ENCODER["out_dim"]
    with pytest.raises(ValueError, match="learn_dustbin: false"):
        AlignmentModule(enc, CosineMatcher(dim), InfoNCELoss())
    AlignmentModule(enc, CosineMatcher(dim, learn_dustbin=False), InfoNCELoss())
    AlignmentModule(enc, CosineMatcher(dim), InfoNCELoss(assignment_weight=0.1))
    with pytest.raises(ValueError, match="assignment_weight"):
        InfoNCELoss(assignment_weight=-1.0)


def test_allocators_chosen_on_validation_are_logged_and_stored(
    tmp_path_factory, fake_root_shared, tmp_path, monkeypatch
):
    # the search itself is tests/allocators/test_tuning.py's; here it returns
    # fixed choices (far from the start) and records what it was given
    import sga.lit.alignment as alignment

    chosen = {
        "mcf": {"tau": 0.0, "c_unmatched": 9.0, "lam": 0.5},
        "mnn": {"threshold": 0.0},
    }
    calls = []

    def fake_tune(name, cached, n_trials, start):  # noqa: ANN001, ANN202
        calls.append((name, len(cached), n_trials, dict(start)))
        return dict(chosen[name]), 0.0

    monkeypatch.setattr(alignment, "tune", fake_tune)
    dm, model, trainer = _validate(
        tmp_path_factory, fake_root_shared, _module(tune_allocators=7)
    )
    n_batches = sum(len(x) for x in dm.val_dataloader())
    assert calls == [
        ("mcf", n_batches, 7, allocator_params(ALLOCATORS)["mcf"]),
        ("mnn", n_batches, 7, allocator_params(ALLOCATORS)["mnn"]),
    ]  # every validation batch of every group, from the current values
    tuned = model.allocators
    assert tuned == chosen and list(tuned) == ["mcf", "mnn"]  # order kept
    logged = trainer.callback_metrics
    for name, params in tuned.items():
        for k, v in params.items():
            assert float(logged[f"val/{name}/{k}"]) == pytest.approx(v)
    # the logged metrics are those of the chosen parameters
    ref = _reference(model, dm, tuned)
    for (name, group), m in ref.items():
        if group != "pooled":
            prefix = f"val/{group}" if name == "mcf" else f"val/{name}/{group}"
            want = m.compute()["f1"].float()
            torch.testing.assert_close(logged[f"{prefix}/f1"], want)
    # the checkpoint carries them to the Aligner
    path = tmp_path / "tuned.ckpt"
    trainer.save_checkpoint(path)
    aligner = Aligner.load(path)
    assert aligner.allocators["mcf"] == tuned["mcf"]
    assert aligner.allocators["mnn"] == tuned["mnn"]
