"""The training entry point: configs, overfitting, DDP, resume, checkpoints."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from _paper import training
from sga.fit import main, resolve_config, resolve_config_args

REPO = Path(__file__).resolve().parents[2]
CONFIGS = sorted(
    p.relative_to(REPO / "configs").as_posix()
    for p in (REPO / "configs").rglob("*.yaml")
    if p.parts[-2] not in ("_base", "debug", "ablation", "demo_variants")  # overlays
)
SMALL = [  # keeps CPU tests quick; the architecture is the config's own
    "--model.init_args.encoder.init_args.width=64",
    "--model.init_args.encoder.init_args.out_dim=64",
]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Iterator[Path]:
    """One cache (synthetic tiny set generated once) for every run of this module."""
    d = tmp_path_factory.mktemp("fit")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SGA_CACHE_DIR", str(d / "cache"))
        yield d


@pytest.fixture
def in_workdir(workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    return workdir


def test_bare_config_names_resolve_against_configs():
    assert resolve_config("h_dgsa.yaml") == str(REPO / "configs" / "h_dgsa.yaml")
    assert resolve_config("f2s/l_dgsa_mcf") == str(
        REPO / "configs" / "f2s" / "l_dgsa_mcf.yaml"
    )
    args = resolve_config_args(
        [
            "fit",
            "--config",
            "h_dgsa.yaml",
            "--config=debug/overfit.yaml",
            "-c",
            "x.yaml",
        ]
    )
    assert args[2].endswith("configs/h_dgsa.yaml")
    assert args[3].endswith("configs/debug/overfit.yaml")
    assert args[5] == "x.yaml"  # unknown names are left for jsonargparse to report


def test_every_variant_of_the_paper_has_a_config():
    for task in ("f2s", "s2s"):
        for v in (
            "l_tgnn_mnn",
            "l_dgsa_mnn",
            "l_dgsa_mcf",
            "h_ffn_mnn",
            "h_tgnn_mnn",
            "h_dgsa_mnn",
            "h_dgsa_mcf",
        ):
            assert f"{task}/{v}.yaml" in CONFIGS


@pytest.mark.parametrize(
    "overlay,flags",
    [
        ("vl", (True, False, False)),
        ("vl_t", (True, True, False)),
        ("vl_g", (True, False, True)),
        ("vl_t_g", (True, True, True)),
    ],
)
@pytest.mark.parametrize(
    "base", ["f2s/l_dgsa_mnn.yaml", "f2s/h_dgsa_mnn.yaml", "demo.yaml"]
)
def test_feature_ablation_overlays_stack_on_any_model_config(base, overlay, flags):
    """configs/ablation/*.yaml (paper Table 10) change only which features the
    encoder reads (and turn modality dropout off), nothing else of the base."""
    common = [*SMALL, "--trainer.logger=false"]  # small: 24 models are built
    plain = main(["--config", base, *common], run=False)
    cli = main(
        ["--config", base, "--config", f"ablation/{overlay}.yaml", *common], run=False
    )
    enc, ref = cli.model.model.encoder, plain.model.model.encoder
    assert (enc.use_vl, enc.use_text, enc.use_size) == flags
    assert cli.model.modality_dropout == {} and not enc.learn_missing
    assert len(enc.convs) == len(ref.convs) and enc.out_dim == ref.out_dim
    assert type(cli.model.model.matcher) is type(plain.model.model.matcher)


# fast_dev_run of one config per kind in the default suite, of every config in
# make test-all (each costs ~11 s on two cores)
REPRESENTATIVE = {"demo.yaml", "f2s/l_dgsa_mcf.yaml"}  # H and L; retrieval: lit tests


@pytest.mark.parametrize(
    "config",
    [
        c if c in REPRESENTATIVE else pytest.param(c, marks=pytest.mark.slow)
        for c in CONFIGS
    ],
)
def test_config_runs_fast_dev_run_on_cpu(config, in_workdir):
    cli = main(["fit", "--config", config, "--config", "debug/fast_dev_run.yaml"])
    assert cli.trainer.state.finished
    assert torch.isfinite(cli.trainer.callback_metrics["train/loss"])
    val = "val/recall@1" if config.startswith("retrieval") else "val/f1"
    assert val in cli.trainer.callback_metrics


def test_h_dgsa_default_sizes_are_the_papers(in_workdir):
    """h_dgsa.yaml builds the paper's H model and training recipe, as the paper's
    text states them (Sec. 5 and the appendix), read from the paper itself."""
    paper = training()
    cli = main(["--config", "h_dgsa.yaml"], run=False)
    enc, matcher = cli.model.model.encoder, cli.model.model.matcher
    assert type(enc).__name__ == "DGSAEncoder" and len(enc.convs) == paper["layers"]
    assert enc.convs[0].heads == paper["heads"] and enc.out_dim == paper["width"]
    assert enc.convs[0].dropout == paper["dropout"]
    assert type(matcher).__name__ == "LightGlue3D" and matcher.dim == paper["width"]
    assert matcher.n_layers == 9  # LightGlue's depth; the paper gives no number
    assert cli.datamodule.batch_size == paper["batch_size"]
    assert cli.trainer.max_epochs == paper["epochs"]
    assert (cli.datamodule.vl_dim, cli.datamodule.text_dim) == (
        enc.vl_dim,
        enc.text_dim,
    )
    opt = cli.model.configure_optimizers()
    assert type(opt).__name__ == paper["optimizer"]
    assert opt.defaults["lr"] == pytest.approx(paper["lr"])
    # the paper's Final model: MCF is the primary allocator (val/f1, the
    # checkpoint's monitor, is MCF's), MNN logged beside it; both chosen on
    # validation at the end of each validation epoch
    assert list(cli.model.allocators) == ["mcf", "mnn"] and cli.model.primary == "mcf"
    assert cli.model.tune_trials > 0


@pytest.mark.slow  # 25 s on two cores
def test_overfit_drives_loss_below_ten_percent(in_workdir):
    # overfit_batches: Lightning turns the training shuffle off, and says so
    with pytest.warns(UserWarning, match="turning off the train dataloader shuffling"):
        cli = main(
            [
                "fit",
                "--config",
                "f2s/l_dgsa_mnn.yaml",
                "--config",
                "debug/overfit.yaml",
                *SMALL,
            ]
        )
    (hist,) = [c for c in cli.trainer.callbacks if type(c).__name__ == "LossHistory"]
    first, last = hist.losses[0], min(hist.losses[-5:])
    assert last < 0.1 * first, (first, last)


def _run(args: list[str], workdir: Path) -> dict:
    cli = main(
        [
            "fit",
            "--config",
            "f2s/l_dgsa_mnn.yaml",
            *SMALL,
            "--trainer.accelerator=cpu",
            "--trainer.devices=1",
            "--trainer.deterministic=true",
            "--trainer.logger=false",
            "--data.synth_preset=tiny",
            "--data.batch_size=8",
            f"--trainer.default_root_dir={workdir}",
            *args,
        ]
    )
    m = cli.trainer.callback_metrics
    state = {k: v.clone() for k, v in cli.model.state_dict().items()}
    return {
        "val/f1": float(m["val/f1"]),
        "val/loss": float(m["val/cross/loss"]),
        "state": state,
    }


@pytest.mark.slow  # 16 s on two cores
def test_resume_continues_like_the_uninterrupted_run(in_workdir):
    ckpt_cb: list[str] = []  # the config's ModelCheckpoint saves last.ckpt
    full = _run(["--trainer.max_epochs=2", "--seed_everything=3"], in_workdir / "full")
    _run(
        ["--trainer.max_epochs=1", "--seed_everything=3", *ckpt_cb], in_workdir / "part"
    )
    last = next((in_workdir / "part").rglob("last.ckpt"))
    # resumed into another folder: Lightning notes the checkpoint's dirpath changed
    with pytest.warns(UserWarning, match="The dirpath has changed"):
        resumed = _run(
            [
                "--trainer.max_epochs=2",
                "--seed_everything=3",
                *ckpt_cb,
                f"--ckpt_path={last}",
            ],
            in_workdir / "part2",
        )
    assert resumed["val/loss"] == pytest.approx(full["val/loss"], abs=1e-6)
    assert resumed["val/f1"] == pytest.approx(full["val/f1"], abs=1e-9)
    for k, v in full["state"].items():
        assert torch.allclose(v, resumed["state"][k], atol=1e-6), k


def test_checkpoint_loads_with_weights_only(in_workdir):
    from sga.pipelines.aligner import Aligner

    main(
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
            f"--trainer.default_root_dir={in_workdir / 'w'}",
        ]
    )
    last = next((in_workdir / "w").rglob("last.ckpt"))
    ckpt = torch.load(last, weights_only=True)
    assert "sga_model_config" in ckpt
    aligner = Aligner.load(last)
    assert aligner.dims == (256, 384)


DDP_PROBE = """
import hashlib, json
from lightning.pytorch.callbacks import Callback

class RecordRank(Callback):
    def __init__(self, out: str):
        self.out, self.seen = out, []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen += [f"{a}|{b}|{c}" for a, b, c in
                      zip(batch.scene0, batch.scene1, batch.frame_id)]

    def on_train_end(self, trainer, pl_module):
        h = hashlib.sha256()
        for k, v in sorted(pl_module.state_dict().items()):
            h.update(k.encode()); h.update(v.detach().cpu().numpy().tobytes())
        doc = {"world": trainer.world_size, "seen": self.seen,
               "weights": h.hexdigest(), "step": trainer.global_step}
        with open(f"{self.out}/rank{trainer.global_rank}.json", "w") as f:
            json.dump(doc, f)
"""


@pytest.mark.slow  # 45 s: two processes, each importing Lightning
def test_two_process_ddp_fit_on_cpu(workdir, tmp_path):
    """A real 2-process gloo DDP fit, in a subprocess so pytest is not relaunched:
    the two ranks train on disjoint pairs and end with the same weights (the
    gradients were all-reduced), after the configured number of steps."""
    (tmp_path / "ddp_probe.py").write_text(DDP_PROBE)
    env = {
        **os.environ,
        "SGA_CACHE_DIR": os.environ["SGA_CACHE_DIR"],
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join(
            [str(tmp_path), os.environ.get("PYTHONPATH", "")]
        ),
    }
    probe = json.dumps(
        {"class_path": "ddp_probe.RecordRank", "init_args": {"out": str(tmp_path)}}
    )
    cmd = [
        sys.executable,
        "-m",
        "sga.fit",
        "fit",
        "--config",
        "f2s/l_dgsa_mnn.yaml",
        "--config",
        "debug/fast_dev_run.yaml",
        *SMALL,
        "--trainer.fast_dev_run=false",
        "--trainer.max_epochs=1",
        "--trainer.limit_train_batches=2",
        "--trainer.limit_val_batches=2",
        "--trainer.devices=2",
        "--trainer.strategy=ddp",
        "--trainer.logger=false",
        f"--trainer.callbacks+={probe}",
    ]
    r = subprocess.run(
        cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "distributed_backend=gloo" in r.stderr + r.stdout
    ranks = [json.loads((tmp_path / f"rank{i}.json").read_text()) for i in (0, 1)]
    assert [d["world"] for d in ranks] == [2, 2]
    assert [d["step"] for d in ranks] == [2, 2]
    seen0, seen1 = (set(d["seen"]) for d in ranks)
    assert seen0 and seen1 and not seen0 & seen1  # each rank its own shard
    assert ranks[0]["weights"] == ranks[1]["weights"]  # synchronised updates


def test_ckpt_path_last_finds_the_previous_versioned_run(in_workdir):
    common = [
        "fit",
        "--config",
        "f2s/l_dgsa_mnn.yaml",
        *SMALL,
        "--trainer.limit_train_batches=2",
        "--trainer.limit_val_batches=1",
        "--data.synth_preset=tiny",
        "--data.batch_size=4",
        "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
        f"--trainer.logger.save_dir={in_workdir / 'versioned'}",
    ]
    first = main([*common, "--trainer.max_epochs=1"])
    assert first.trainer.global_step == 2
    # the resumed run logs into a new version: Lightning notes the new dirpath
    with pytest.warns(UserWarning, match="The dirpath has changed"):
        again = main([*common, "--trainer.max_epochs=2", "--ckpt_path=last"])
    assert again.trainer.global_step == 4  # continued, not restarted
    assert again.trainer.logger.version == 1


@pytest.mark.parametrize("config", CONFIGS)
def test_every_config_is_yaml_whose_class_paths_import(config):
    """Cheap check of every config in the default suite (test-all fits each)."""
    import importlib

    import yaml

    def class_paths(v):  # noqa: ANN001, ANN202
        if isinstance(v, dict):
            if isinstance(v.get("class_path"), str):
                yield v["class_path"]
            for x in v.values():
                yield from class_paths(x)
        elif isinstance(v, list):
            for x in v:
                yield from class_paths(x)

    doc = yaml.safe_load((REPO / "configs" / config).read_text())
    assert isinstance(doc, dict) and "model" in doc, config
    found = list(class_paths(doc))
    assert found, config
    for path in found:
        module, _, name = path.rpartition(".")
        assert hasattr(importlib.import_module(module), name), path


@pytest.mark.parametrize(
    "model",
    [
        pytest.param(m, marks=pytest.mark.slow) if m != "h_tgnn" else m
        for m in ("h_ffn", "h_tgnn", "l_tgnn")
    ],
)
def test_the_demo_scale_variants_train_the_encoder_they_name(model, in_workdir):
    """configs/demo_variants/ on demo.yaml / demo_l.yaml (sga.experiments, Tables
    3-5): the encoder swapped, the demo's width, the base's matcher."""
    from sga.pipelines.plans.common import SCALES

    configs = SCALES["demo"].models[model]
    args = ["fit"]
    for c in configs:
        assert (REPO / "configs" / c).is_file(), c
        args += ["--config", c]
    cli = main([*args, "--config", "debug/fast_dev_run.yaml"])
    assert cli.trainer.state.finished
    enc = cli.model.model.encoder
    want = {"h_ffn": "FFNEncoder", "h_tgnn": "TGNNEncoder", "l_tgnn": "TGNNEncoder"}
    assert type(enc).__name__ == want[model] and enc.out_dim == 128
    matcher = "LightGlue3D" if model.startswith("h") else "CosineMatcher"
    assert type(cli.model.model.matcher).__name__ == matcher
