"""Training is worth it: a short fit beats the zero-shot cosine on cross-scan."""

from __future__ import annotations

import pytest

from sga.fit import main as fit
from sga.pipelines.matching_eval import run_evaluation

# one epoch of the L demo (configs/demo_l.yaml: DGSA width 128 + the cosine
# matcher, InfoNCE) on the default synthetic set, seed 0: about 2.5 min on two
# cores; validation during the fit reads 100 pairs per group
SHORT_FIT = [
    "fit",
    "--config",
    "demo_l.yaml",
    "--seed_everything=0",
    "--trainer.max_epochs=1",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--data.max_eval_pairs=100",
]


@pytest.mark.slow
def test_one_epoch_of_the_l_demo_beats_vlm_bert_on_cross_scan(tmp_path, monkeypatch):
    """The paper protocol (our MNN at the appendix's 0.1, the baseline's
    threshold tuned on validation, 20 Optuna trials), on the whole test groups:
    the short fit's cross-scan F1 is at least 0.03 above VLM+Bert CosSim's
    (measured: 0.709 vs 0.667)."""
    monkeypatch.setenv("SGA_CACHE_DIR", str(tmp_path / "cache"))  # generated here
    cli = fit([*SHORT_FIT, f"--trainer.default_root_dir={tmp_path / 'run'}"])
    ckpt = cli.trainer.checkpoint_callback.last_model_path
    summary, _ = run_evaluation(
        [ckpt],
        out=tmp_path / "eval",
        baselines=["vlm_bert"],
        allocators=["mnn"],
    )
    cross = summary["cross"]
    (ours,) = [k for k in cross if k.endswith("+ MNN")]
    assert cross[ours]["f1"] >= cross["VLM+Bert CosSim"]["f1"] + 0.03, cross
