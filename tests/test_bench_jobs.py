"""The bench's job runner (bench/variants.py): fits before their evaluations,
claims shared by workers, a failed fit stops the others."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import variants  # noqa: E402


def _jobs() -> list:
    J = variants.Job
    return [J("a", 0, tag="a_s0"), J("a", 0), J("b", 1), J("b", 1, tag="b_s1")]


def test_a_worker_runs_each_job_once_and_fits_first(tmp_path, monkeypatch):
    done = []

    def fake(runs, job, command):
        if job.tag:
            assert (runs / "claims" / job.fit).read_text() == "done"
        done.append(job.name)

    monkeypatch.setattr(variants, "do", fake)
    (tmp_path / "claims").mkdir()
    variants._worker(tmp_path, _jobs(), "cmd")
    assert done == ["fit_a_s0", "eval_a_s0", "fit_b_s1", "eval_b_s1"]
    variants._worker(tmp_path, _jobs(), "cmd")  # a second worker finds nothing left
    assert len(done) == 4
    states = {p.name: p.read_text() for p in (tmp_path / "claims").iterdir()}
    assert set(states.values()) == {"done"} and len(states) == 4


def test_a_failed_fit_is_marked_and_stops_the_next_worker(tmp_path, monkeypatch):
    def fake(runs, job, command):
        if job.name == "fit_a_s0":
            raise ValueError("boom")

    monkeypatch.setattr(variants, "do", fake)
    (tmp_path / "claims").mkdir()
    with pytest.raises(ValueError, match="boom"):
        variants._worker(tmp_path, _jobs(), "cmd")
    assert (tmp_path / "claims" / "fit_a_s0").read_text() == "failed"
    with pytest.raises(RuntimeError, match="a fit failed"):
        variants._worker(tmp_path, _jobs(), "cmd")


def test_one_worker_fits_each_model_once_and_evaluates_its_checkpoint(
    tmp_path, monkeypatch
):
    """In one process the jobs run in list order: an evaluation listed before its
    fit fits on demand, the fit job then reuses that checkpoint, and every
    evaluation reads the checkpoint of its own variant and seed."""
    fits, evals = [], []

    def checkpoint(runs, variant, seed, overrides, config):  # noqa: ANN001, ANN202
        path = runs / f"{variant}_s{seed}.ckpt"
        if not path.exists():  # a fit
            fits.append((variant, seed))
            path.write_text("weights")
        return path

    def evaluate(runs, ckpt, tag, command, without):  # noqa: ANN001, ANN202
        evals.append((tag, ckpt.name))

    monkeypatch.setattr(variants, "checkpoint", checkpoint)
    monkeypatch.setattr(variants, "evaluate", evaluate)
    variants.run_jobs(tmp_path, _jobs(), "cmd", workers=1)
    assert fits == [("a", 0), ("b", 1)]  # once each, though two jobs name each
    assert evals == [("a_s0", "a_s0.ckpt"), ("b_s1", "b_s1.ckpt")]
