"""The experiments command (sga.experiments, sga.pipelines.table_plans): plans,
the Slurm dry run, tables rendered beside the paper's numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sga.experiments import main
from sga.pipelines import table_plans as ex
from sga.pipelines.jobs import Outcome
from sga.report import paper_numbers as paper


def test_a_paper_scale_slurm_dry_run_asks_for_gpus_time_and_memory(tmp_path, capsys):
    argv = ["run", "3", "10", "--scale", "paper", "--launcher", "slurm", "--dry-run"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    fits = [ln for ln in out.splitlines() if ln.split()[1:2] == ["fit_h_dgsa_s0"]]
    assert fits and "measured" in fits[0]
    sbatch = out.splitlines()[out.splitlines().index(fits[0]) + 1]
    for flag in ("--gpus-per-node=1", "--cpus-per-task=8", "--mem=64GB", "--time=2880"):
        assert flag in sbatch, sbatch
    # the baselines, 6 models x 3 seeds (fit + eval), 2 models x 4 feature sets x
    # 3 seeds (fit + eval)
    assert "plan: 85 jobs" in out
    assert not (tmp_path / "paper" / "jobs").exists()


def test_every_table_is_planned_or_said_to_be_missing(capsys, tmp_path):
    assert main(["run", "all", "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for n in ex.NOT_PLANNED:
        assert f"table {n}: not planned yet" in out
    assert main(["run", "99"]) == 2
    assert "no table '99'" in capsys.readouterr().err
    assert main(["list"]) == 0
    assert "03, 04, 05" in capsys.readouterr().out


def _results(folder: Path, rows: dict[str, float]) -> Outcome:
    folder.mkdir(parents=True)
    res = {
        g: {m: {k: f1 for k in paper.METRIC_KEYS} for m, f1 in rows.items()}
        for g in ex.GROUPS
    }
    (folder / "results.json").write_text(json.dumps({"results": res}))
    return Outcome(folder.name, str(folder), "done", result=str(folder))


def test_the_matching_tables_put_the_papers_f1_beside_ours(tmp_path):
    scale = ex.SCALES["demo"]
    outcomes = {
        "eval_baselines": _results(tmp_path / "b", {"VLM+Bert CosSim": 0.8}),
    }
    for i, model in enumerate(scale.models):
        for s in range(2):
            f1 = 0.5 + 0.01 * i + 0.02 * s
            outcomes[f"eval_fit_{model}_s{s}"] = _results(
                tmp_path / f"{model}{s}",
                {f"x/{model} + MNN": f1, f"x/{model} + MCF": f1},
            )
    tables = ex.render_matching(outcomes, scale, seeds=2)
    assert set(tables) == {"03", "04", "05"}
    written = ex.write_tables(tmp_path / "out", tables, {"scale": "demo"})
    assert {p.name for p in written} >= {"table_03.md", "table_03.json"}
    doc = json.loads((tmp_path / "out" / "table_03.json").read_text())
    rows = {r["method"]: r for r in doc["rows"]}
    h = rows["Ours H DGSA + MCF (demo)"]
    assert h["paper_f1"] == 0.929 and h["per_seed"]["f1"] == [0.5, 0.52]
    assert h["diff"] == pytest.approx(0.51 - 0.929, abs=1e-4)
    assert rows["VLM+Bert CosSim"]["paper_f1"] == 0.836
    assert rows["SG-Reg-style (demo)"]["paper_f1"] == 0.172
    md = (tmp_path / "out" / "table_04.md").read_text()
    assert "| Ours L T-GNN + MNN (demo) |" in md and "0.548" in md  # the paper's F1
    assert "Seeds: 2" in md


def test_a_results_file_that_is_not_an_evaluations_is_a_data_error(tmp_path):
    from sga.data.errors import DataError

    (tmp_path / "results.json").write_text('{"other": 1}')
    with pytest.raises(DataError, match="not an evaluation's results"):
        ex.read_results(Outcome("e", str(tmp_path), "done", result=str(tmp_path)))
    with pytest.raises(DataError):
        ex.read_results(Outcome("e", str(tmp_path), "done", result=str(tmp_path / "x")))


def test_the_radar_figure_is_copied_beside_its_page(tmp_path):
    jobs = ex.radar_jobs(ex.SCALES["demo"], 1)
    (ev,) = [j for j in jobs if j.name == "eval_radar_f2s"]
    assert len(ev.needs) == len(ex.SCALES["demo"].models)  # every model, seed 0
    folder = tmp_path / "ev"
    folder.mkdir()
    (folder / "radar.png").write_bytes(b"\x89PNG fake")
    out = {"eval_radar_f2s": Outcome("e", str(folder), "done", result=str(folder))}
    written = ex.write_tables(
        tmp_path / "o", ex.render_radar(out, ex.SCALES["demo"], 1), {}
    )
    assert {p.name for p in written} == {
        "figure_radar_f2s.png",
        "figure_radar.md",
        "figure_radar.json",
    }
    assert (tmp_path / "o" / "figure_radar_f2s.png").read_bytes() == b"\x89PNG fake"
    assert "](figure_radar_f2s.png)" in (tmp_path / "o" / "figure_radar.md").read_text()
