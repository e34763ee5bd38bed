"""`make demo`'s recipe: the fit it runs is the one whose 3 seeds are recorded
(``bench/bench_seeds.py --task all``), and its checkpoint is what it evaluates."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

import sga.demo as demo
from sga.pipelines.plans.common import SCALES, fit_job


@pytest.fixture
def calls(monkeypatch, tmp_path):
    """sga.demo with its four steps recorded instead of run."""
    got: dict[str, list[str]] = {}

    class DataModule:
        data_root = tmp_path / "synth"

        def prepare_data(self) -> None:
            got["prepare"] = []

    def fit(argv):
        got["fit"] = argv
        cb = SimpleNamespace(best_model_path="best.ckpt", last_model_path="last.ckpt")
        return SimpleNamespace(trainer=SimpleNamespace(checkpoint_callback=cb))

    monkeypatch.setattr(demo, "ScanNetSGDataModule", DataModule)
    monkeypatch.setattr(demo, "stats_main", lambda argv: got.setdefault("stats", argv))
    monkeypatch.setattr(demo, "fit_main", fit)
    monkeypatch.setattr(demo, "eval_main", lambda argv: got.setdefault("eval", argv))
    return got


def _options(argv):
    return [a for a in argv if a != "fit"]


def test_the_demo_trains_the_recorded_recipe(calls):
    demo.main(["--out", "o"])
    assert calls["fit"] == ["fit", "--config", "demo.yaml", "--data.task=all"]
    recorded = fit_job("s0", ("demo.yaml",), 0, SCALES["demo"], task="all").argv
    # every option of the demo's fit is in the seeds bench's fit, which adds only
    # the seed, the job folder and the switched-off logging
    assert set(_options(calls["fit"])) <= set(recorded), recorded
    assert calls["eval"] == ["--ckpt", "best.ckpt", "--out", "o"]


def test_the_demo_takes_another_task_and_budget(calls):
    demo.main(["--task", "f2s", "--max-epochs", "1"])
    assert calls["fit"][-2:] == ["--data.task=f2s", "--trainer.max_epochs=1"]


def test_the_demo_refuses_an_unknown_task(calls, capsys):
    with pytest.raises(SystemExit):
        demo.main(["--task", "frames"])
    assert "invalid choice" in capsys.readouterr().err and "fit" not in calls


def test_the_plans_know_the_datamodules_tasks():
    from sga.data.datamodule import TRAINING_TASKS
    from sga.pipelines.plans.common import TASKS

    assert TASKS == TRAINING_TASKS
