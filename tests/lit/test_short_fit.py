"""A short fit learns something the zero-shot baselines do not: one epoch of the
demo config on the default synthetic set beats VLM+Bert CosSim on cross-scan."""

from __future__ import annotations

import json
import time

import pytest

from sga.data.datamodule import ScanNetSGDataModule
from sga.fit import main as fit
from sga.pipelines.evaluation import run_evaluation


@pytest.mark.slow  # ~2 min of data generation, ~2.5 min of fit, ~1 min of evaluation
def test_one_epoch_of_the_demo_beats_vlm_bert_on_cross_scan(tmp_path, monkeypatch):
    monkeypatch.setenv("SGA_CACHE_DIR", str(tmp_path / "cache"))
    ScanNetSGDataModule().prepare_data()  # the default set, generated outside the fit
    t = time.perf_counter()
    cli = fit(
        [
            "fit",
            "--config",
            "demo.yaml",
            "--seed_everything=0",
            "--trainer.max_epochs=1",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            f"--trainer.default_root_dir={tmp_path / 'run'}",
        ]
    )
    fit_s = time.perf_counter() - t  # reported, not asserted (bench/ times things)
    ckpt = cli.trainer.checkpoint_callback.last_model_path
    summary, _ = run_evaluation(
        [ckpt], out=tmp_path / "eval", baselines=("vlm_bert",), tune_trials=10
    )
    cross = summary["cross"]
    (ours,) = [v["f1"] for k, v in cross.items() if k.endswith("+ MCF")]
    base = cross["VLM+Bert CosSim"]["f1"]
    print(json.dumps({"fit_s": round(fit_s), "ours": ours, "vlm_bert": base}))
    assert ours >= base + 0.03, (ours, base)
