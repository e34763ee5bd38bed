"""The experiments command (sga.experiments, sga.pipelines.plans): plans,
the Slurm dry run, tables rendered beside the paper's numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sga.data.errors import DataError
from sga.experiments import main
from sga.pipelines.jobs import Outcome
from sga.pipelines.plans import (
    common,
    matching,
    place_retrieval,
    point_registration,
    registry,
    setup_tables,
    subscan_matching,
    training_regimes,
)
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
    for n in registry.NOT_PLANNED:
        assert f"table {n}: not planned yet" in out
    assert main(["run", "99"]) == 2
    assert "no table '99'" in capsys.readouterr().err
    assert main(["list"]) == 0
    assert "03, 04, 05" in capsys.readouterr().out


def _results(folder: Path, rows: dict[str, float]) -> Outcome:
    folder.mkdir(parents=True)
    res = {
        g: {m: {k: f1 for k in paper.METRIC_KEYS} for m, f1 in rows.items()}
        for g in matching.GROUPS
    }
    (folder / "results.json").write_text(json.dumps({"results": res}))
    return Outcome(folder.name, str(folder), "done", result=str(folder))


def test_the_matching_tables_put_the_papers_f1_beside_ours(tmp_path):
    scale = common.SCALES["demo"]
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
    tables = matching.render_matching(outcomes, scale, seeds=2)
    assert set(tables) == {"03", "04", "05"}
    written = registry.write_tables(tmp_path / "out", tables, {"scale": "demo"})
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

    (tmp_path / "results.json").write_text('{"other": 1}')
    with pytest.raises(DataError, match="not an evaluation's results"):
        common.read_results(Outcome("e", str(tmp_path), "done", result=str(tmp_path)))
    with pytest.raises(DataError):
        common.read_results(
            Outcome("e", str(tmp_path), "done", result=str(tmp_path / "x"))
        )


def test_the_radar_figure_is_copied_beside_its_page(tmp_path):
    jobs = matching.radar_jobs(common.SCALES["demo"], 1)
    (ev,) = [j for j in jobs if j.name == "eval_radar_f2s"]
    assert len(ev.needs) == len(common.SCALES["demo"].models)  # every model, seed 0
    folder = tmp_path / "ev"
    folder.mkdir()
    (folder / "radar.png").write_bytes(b"\x89PNG fake")
    out = {"eval_radar_f2s": Outcome("e", str(folder), "done", result=str(folder))}
    written = registry.write_tables(
        tmp_path / "o", matching.render_radar(out, common.SCALES["demo"], 1), {}
    )
    assert {p.name for p in written} == {
        "figure_radar_f2s.png",
        "figure_radar.md",
        "figure_radar.json",
    }
    assert (tmp_path / "o" / "figure_radar_f2s.png").read_bytes() == b"\x89PNG fake"
    assert "](figure_radar_f2s.png)" in (tmp_path / "o" / "figure_radar.md").read_text()


def test_the_retrieval_tables_start_each_cls_module_from_its_models_fit(tmp_path):
    scale = common.SCALES["demo"]
    jobs = {j.name: j for j in place_retrieval.retrieval_jobs(scale, 2)}
    cls = jobs["fit_retrieval_h_dgsa_s1"]
    assert cls.needs == ("fit_h_dgsa_s1",)  # its encoder: that seed's H fit
    assert "--model.init_args.freeze_encoder=true" in cls.argv
    assert "demo_retrieval.yaml" in cls.argv
    ev = jobs["eval_retrieval_s0"]
    assert set(ev.needs) == {
        "fit_l_dgsa_s0",
        "fit_h_dgsa_s0",
        "fit_retrieval_l_dgsa_s0",
        "fit_retrieval_h_dgsa_s0",
    }
    assert ev.argv[ev.argv.index("--groups") + 1] == "cross"  # the paper's test set
    outcomes = {}
    for s in range(2):
        res = {}
        for name in ("Ours L", "Ours H"):
            rerank = [{"method": "baseline", "k": None}] + [
                {"method": m, "k": k}
                for m in ("direct", "weighted")
                for k in (5, 10, 20)
            ]
            for i, row in enumerate(rerank):
                row.update({"recall@1": 0.5 + 0.01 * i + 0.1 * s, "ms_per_query": 20.0})
            res[name] = {
                "recall": {str(k): 0.5 + 0.1 * s for k in (1, 5, 10, 20)},
                "rerank": rerank,
                "queries": 7,
                "database": 3,
            }
        folder = tmp_path / f"ev{s}"
        folder.mkdir()
        (folder / "retrieval.json").write_text(json.dumps({"results": res}))
        done = Outcome("e", str(folder), "done", result=str(folder))
        outcomes[f"eval_retrieval_s{s}"] = done
    tables = place_retrieval.render_retrieval(outcomes, scale, 2)
    registry.write_tables(tmp_path / "o", tables, {})
    t6 = json.loads((tmp_path / "o" / "table_06.json").read_text())
    (h,) = [r for r in t6["rows"] if r["method"] == "Ours H (demo)"]
    assert h["per_seed"]["recall@1"] == [0.5, 0.6] and h["paper"]["recall@5"] == 0.88
    assert h["diff@1"] == pytest.approx(0.55 - 0.63)
    t7 = json.loads((tmp_path / "o" / "table_07.json").read_text())
    rows = {r["method"]: r for r in t7["rows"]}
    w = rows["Ours L (demo) + Top 20 + weighted rerank"]
    assert w["paper"] == {"recall@1": 0.69, "time_s": 0.015}
    assert w["per_seed"]["recall@1"] == pytest.approx([0.56, 0.66])
    md = (tmp_path / "o" / "table_07.md").read_text()
    assert "| Ours H (demo) + baseline |" in md and "0.835" in md
    assert "7 frames against a database of 3" in md


def test_the_registration_tables_name_their_pairs_and_the_rows_not_run(tmp_path):
    scale = common.SCALES["demo"]
    jobs = {j.name: j for j in point_registration.registration_jobs(scale, 3)}
    ev = jobs["eval_registration_f2s"]
    assert set(ev.needs) == {"build_scannet", "fit_h_dgsa_s0"}  # one seed, said
    assert ev.argv[ev.argv.index("--groups") + 1] == "cross"
    assert jobs["build_scannet"].argv[:2] == ("--scans", scale.scans)
    build, reg = tmp_path / "b", tmp_path / "r"
    build.mkdir()
    reg.mkdir()
    q = {
        str(t): {"fitness": f, "inlier_rmse": 0.02, "overlap": 0.9}
        for t, f in ((0.05, 0.6), (0.1, 0.8))
    }
    report = {"scans": {"s_00": {}, "s_01": {"registration_to_00": {"quality": q}}}}
    (build / "build_report.json").write_text(json.dumps(report))
    row = {"time_s": 1.5, "failed": 1, "n": 3}
    for k in ("0.5m_5deg", "1m_10deg", "2m_15deg"):
        row |= {f"sr@{k}": 0.25, f"rre@{k}": 1.0, f"rte@{k}": float("nan")}
    rows = {"Global FPFH": row, "GT pairs + Cropped FPFH": row, "x + Cropped FPFH": row}
    groups = {"cross": {"n_pairs": 3, "rows": rows}}
    (reg / "registration.json").write_text(json.dumps({"groups": groups}))
    outcomes = {
        "build_scannet": Outcome("b", str(build), "done", result=str(build)),
        "eval_registration_f2s": Outcome("r", str(reg), "done", result=str(reg)),
    }
    tables = point_registration.render_registration(outcomes, scale, 1)
    registry.write_tables(tmp_path / "o", tables, {})
    t9 = json.loads((tmp_path / "o" / "table_09.json").read_text())
    assert t9["scans"] == ["s_01"]  # the reference scan is not registered
    assert t9["rows"][0]["fitness"] == [0.6, 0.6] and t9["rows"][0]["rmse_cm"][0] == 2
    assert t9["rows"][1]["paper"]["fitness"] == [0.844, 0.899]
    md13 = (tmp_path / "o" / "table_13.md").read_text()
    assert "| x + Cropped FPFH | 0.250 (0.201) | 1.00 (1.97) | — (0.078) |" in md13
    assert "| GT pairs + Cropped FPFH | 0.250 | 1.00 | — |" in md13  # no paper row
    assert "One2One GeoTrans | not run (0.016)" in md13
    assert "cannot be installed here" in md13 and "3 cross-scan" in md13
    (build / "build_report.json").write_text(json.dumps({"scans": {"s_00": {}}}))
    with pytest.raises(DataError, match="registered no scan"):
        point_registration.render_registration(outcomes, scale, 1)


def test_the_s2s_table_and_figures_come_from_one_evaluation_per_seed(tmp_path):
    scale = common.SCALES["demo"]
    jobs = {j.name: j for j in subscan_matching.s2s_jobs(scale, 2)}
    fit = jobs["fit_h_tgnn_s2s_s1"]
    assert "--data.task=s2s" in fit.argv and "demo_variants/h_tgnn.yaml" in fit.argv
    assert "S2S pairs" in fit.basis and "the H DGSA rate" in fit.basis
    ev0, ev1 = jobs["eval_s2s_s0"], jobs["eval_s2s_s1"]
    assert len(ev0.needs) == len(scale.models) and "s2s" in ev0.argv
    assert "--baselines" not in ev0.argv and "--baselines" in ev1.argv  # seed 0
    outcomes = {}
    for s in range(2):
        folder = tmp_path / f"e{s}"
        folder.mkdir()
        rows = {
            f"{subscan_matching.method_name(m, scale)} + MNN": 0.5 + 0.1 * s
            for m in scale.models
        }
        if s == 0:
            rows["VLM+Bert CosSim"] = 0.4
            for png in ("radar.png", "s2s_overlap.png"):
                (folder / png).write_bytes(b"\x89PNG")
        res = {
            "subscan": {m: {k: v for k in paper.METRIC_KEYS} for m, v in rows.items()}
        }
        (folder / "results.json").write_text(json.dumps({"results": res}))
        outcomes[f"eval_s2s_s{s}"] = Outcome(
            "e", str(folder), "done", result=str(folder)
        )
    tables = subscan_matching.render_s2s(outcomes, scale, 2)
    written = {p.name for p in registry.write_tables(tmp_path / "o", tables, {})}
    assert {"table_08.md", "figure_radar_s2s.png", "figure_overlap.png"} <= written
    doc = json.loads((tmp_path / "o" / "table_08.json").read_text())
    rows = {r["method"]: r for r in doc["rows"]}
    h = rows["Ours H DGSA (demo) + MNN"]
    assert h["per_seed"]["f1"] == [0.5, 0.6] and h["paper_f1"] == 0.589
    assert rows["SG-Reg-style (demo) + MNN"]["paper_f1"] == 0.107
    assert rows["VLM+Bert CosSim"]["paper_f1"] == 0.530
    assert "](figure_overlap.png)" in (tmp_path / "o" / "figure_overlap.md").read_text()


def _eval_folder(folder: Path, rows: dict[str, dict[str, float]]) -> Outcome:
    """An evaluation's results: {group: {method: f1}} -> every metric = f1."""
    folder.mkdir()
    res = {
        g: {m: {k: v for k in paper.METRIC_KEYS} for m, v in ms.items()}
        for g, ms in rows.items()
    }
    (folder / "results.json").write_text(json.dumps({"results": res}))
    return Outcome(folder.name, str(folder), "done", result=str(folder))


def test_fine_tuned_and_all_data_rows_gain_over_the_same_models_usual_fits(tmp_path):
    scale = common.SCALES["demo"]
    jobs = {j.name: j for j in training_regimes.joint_jobs(scale, 2)}
    ft = jobs["fit_h_dgsa_ft_s2s_s1"]
    assert ft.needs == ("fit_h_dgsa_s1",) and "--data.task=s2s" in ft.argv
    assert "--data.task=all" in jobs["fit_l_dgsa_joint_s0"].argv
    s2s = {j.name: j for j in subscan_matching.s2s_jobs(scale, 1)}
    assert jobs["fit_h_dgsa_s2s_s0"] == s2s["fit_h_dgsa_s2s_s0"]  # shared, one run
    ev = jobs["eval_joint_s0"]
    assert ev.argv[ev.argv.index("--task") + 1] == "all"
    outcomes = {}
    for s in range(2):
        sub = {
            "Ours L DGSA (demo) + MNN": 0.5,
            "Ours L DGSA (demo), fine-tuned + MNN": 0.55 + 0.1 * s,
            "Ours H DGSA (demo) + MNN": 0.6,
            "Ours H DGSA (demo), fine-tuned + MNN": 0.62,
        }
        outcomes[f"eval_s2s_ft_s{s}"] = _eval_folder(
            tmp_path / f"ft{s}", {"subscan": sub}
        )
        joint = {
            g: {
                f"Ours {m} DGSA (demo), all data + {a}": 0.7
                for m in "LH"
                for a in ("MNN", "MCF")
            }
            for g in (*matching.GROUPS, "subscan")
        }
        outcomes[f"eval_joint_s{s}"] = _eval_folder(tmp_path / f"j{s}", joint)
        for m in ("l_dgsa", "h_dgsa"):  # rows named by each seed's run folder
            run = f"jobs/fit_{m}_s{s}-{s}abc"
            rows = {
                g: {f"{run} + MCF": 0.65 - 0.1 * s, f"{run} + MNN": 0.1}
                for g in matching.GROUPS
            }
            outcomes[f"eval_fit_{m}_s{s}"] = _eval_folder(tmp_path / f"{m}{s}", rows)
    tables = training_regimes.render_joint(outcomes, scale, 2)
    assert set(tables) == {"12"}
    tables |= training_regimes.render_finetune(outcomes, scale, 2)
    rows11 = {r["method"]: r for r in tables["11"][1]["rows"]}
    lt = rows11["Ours L DGSA + MNN (demo), fine-tuned from F2S"]
    assert lt["per_seed"]["f1"] == pytest.approx([0.55, 0.65])
    assert lt["gain"]["f1"] == pytest.approx(0.1)
    h = rows11["Ours H DGSA + MNN (demo), fine-tuned from F2S"]
    assert h["gain"]["f1"] == pytest.approx(0.02)
    assert h["paper_gain"]["f1"] == pytest.approx(0.633 - 0.589)
    rows12 = {(r["method"], r["group"]): r for r in tables["12"][1]["rows"]}
    cross = rows12["Ours L DGSA + MCF (demo), all data", "cross"]
    assert cross["gain"]["f1"] == pytest.approx(0.1)  # over the F2S fits' MCF rows
    assert cross["paper_gain"]["f1"] == pytest.approx(0.719 - 0.723)
    s2s_row = rows12["Ours H DGSA + MNN (demo), all data", "subscan"]
    assert s2s_row["gain"]["f1"] == pytest.approx(0.1)  # over the S2S-only fit
    assert "no open-vocabulary training pairs" in tables["12"][0]
    del joint["open_vocab"]  # an evaluation without a group: said, not a KeyError
    outcomes["eval_joint_s0"] = _eval_folder(tmp_path / "nov", joint)
    with pytest.raises(DataError, match="no open_vocab test group"):
        training_regimes.render_joint(outcomes, scale, 2)


def test_a_matching_table_without_its_group_says_so(tmp_path):
    scale = common.SCALES["demo"]
    outcomes = {
        "eval_baselines": _eval_folder(tmp_path / "b", {"self": {}, "cross": {}})
    }
    for m in scale.models:
        rows = {
            g: {f"x/{m} + MNN": 0.5, f"x/{m} + MCF": 0.5} for g in ("self", "cross")
        }
        outcomes[f"eval_fit_{m}_s0"] = _eval_folder(tmp_path / m, rows)
    tables = matching.render_matching(outcomes, scale, 1)
    assert "not measured: the test data has no open_vocab group" in tables["05"][0]


def test_the_variants_table_reads_each_models_encoder_and_matcher_from_its_configs(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(Path(__file__).resolve().parents[2])  # configs/ of the repo
    md, doc = setup_tables.render_variants({}, common.SCALES["demo"], 1)["02"]
    rows = {r["method"]: r for r in doc["rows"]}
    assert rows["Ours H T-GNN + MNN"]["encoder"] == "TGNNEncoder"
    assert rows["Ours H T-GNN + MNN"]["matcher"] == "LightGlue3D (H)"
    assert rows["Ours L DGSA + MCF"]["matcher"] == "Eff. Matcher (L)"
    assert "`demo.yaml`, `demo_variants/h_ffn.yaml`" in md
    assert setup_tables.variant_jobs(common.SCALES["demo"], 1) == []


def test_the_statistics_table_is_the_stats_commands_page(tmp_path, shared_data):
    from sga.data.stats import main as stats_main

    (job,) = setup_tables.stats_jobs(common.SCALES["paper"], 1)
    assert job.argv[:2] == ("--synth-preset", "paper")
    root = shared_data / "scannet-sg" / "pkl_example"
    out = tmp_path / "s"
    stats_main([str(root), "--out", str(out)])
    outcome = Outcome("s", str(out), "done", result=str(out))
    md, doc = setup_tables.render_stats(
        {"dataset_stats": outcome}, common.SCALES["demo"], 1
    )["01"]
    assert md.startswith("### Table 1") and "\n#### Pairs" in md
    assert "\n# " not in md and doc["stats"]["groups"]


def test_the_s2s_registration_table_cuts_subscans_and_uses_table_8s_fit(tmp_path):
    scale = common.SCALES["demo"]
    fit, ev = point_registration.s2s_registration_jobs(scale, 3)
    s2s = {j.name: j for j in subscan_matching.s2s_jobs(scale, 1)}
    assert fit == s2s["fit_h_dgsa_s2s_s0"] and ev.needs == (fit.name,)
    assert ev.argv[ev.argv.index("--subscans-of") + 1] == scale.scans
    assert ev.argv[ev.argv.index("--allocator") + 1] == "mnn"
    row = {"time_s": 2.0, "failed": 0, "n": 4}
    for k in ("0.5m_5deg", "1m_10deg", "2m_15deg"):
        row |= {f"sr@{k}": 0.5, f"rre@{k}": 2.0, f"rte@{k}": 0.1}
    groups = {"subscan": {"n_pairs": 4, "rows": {"best + One2One FPFH": row}}}
    (tmp_path / "registration.json").write_text(json.dumps({"groups": groups}))
    done = Outcome("r", str(tmp_path), "done", result=str(tmp_path))
    tables = point_registration.render_s2s_registration(
        {"eval_registration_s2s": done}, scale, 1
    )
    md = tables["14"][0]
    assert "| best + One2One FPFH | 0.500 (0.261) | 2.00 (3.00) | 0.100 (0.222)" in md
    assert "on 4 pairs of partial subscans" in md and "708" in md


@pytest.mark.slow  # cutting a pair from a real scan: ~10 s on two cores
def test_subscan_pairs_are_cut_from_the_scans_of_a_folder(tmp_path, shared_data):
    from sga.pipelines.registration_eval import subscan_pairs

    scans = shared_data / "scannet" / "scans"
    pairs = subscan_pairs(scans, 1, seed=0)  # one trial: one scan read
    assert [p.name for p in pairs] == ["subscan/scene0000_00/s0/0"]
    for p in pairs:
        assert p.group == "subscan" and len(p.sample["matches0"]) == len(
            p.graphs[0].ids
        )
        assert p.T_gt.shape == (4, 4)
    with pytest.raises(DataError, match="no sceneXXXX_YY scan folder"):
        subscan_pairs(tmp_path, 1)


def _no_jobs(scale, seeds):
    return []


def _bad_render(outcomes, scale, seeds):
    raise DataError("not an evaluation's results", path="x.json")


def test_a_plan_that_cannot_render_leaves_the_others_written(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(Path(__file__).resolve().parents[2])  # configs/ of the repo
    plans = {**registry.PLANS, "bad": registry.Table(("98",), _no_jobs, _bad_render)}
    monkeypatch.setattr(registry, "PLANS", plans)
    monkeypatch.setattr(registry, "TABLES", {**registry.TABLES, "98": "bad"})
    assert main(["run", "98", "02", "--out", str(tmp_path)]) == 1
    assert "tables 98: not written: " in capsys.readouterr().err
    assert (tmp_path / "demo" / "table_02.md").is_file()  # rendered after "bad"
    done = json.loads((tmp_path / "demo" / "outcomes.json").read_text())
    assert done["unwritten"] == ["bad"] and "98 02" in done["command"]


def test_two_different_jobs_under_one_name_are_refused(tmp_path, monkeypatch):
    from sga.pipelines.jobs import Job

    def one(scale, seeds):
        return [Job("x", "sga.fit", ("a",))]

    def other(scale, seeds):
        return [Job("x", "sga.fit", ("b",))]

    plans = {
        "p": registry.Table(("96",), one, _bad_render),
        "q": registry.Table(("97",), other, _bad_render),
    }
    monkeypatch.setattr(registry, "PLANS", plans)
    monkeypatch.setattr(registry, "TABLES", {"96": "p", "97": "q"})
    with pytest.raises(ValueError, match="two different jobs named 'x'"):
        main(["run", "96", "97", "--dry-run", "--out", str(tmp_path)])


def test_the_many_to_one_figure_draws_every_methods_recall_on_those_nodes(tmp_path):
    scale = common.SCALES["demo"]

    def folder(name: str, rows: dict[str, float]) -> Outcome:
        res = {
            g: {
                m: {"m2o_recall": r, "m2o_n_samples": 7}
                | {k: 0.5 for k in paper.METRIC_KEYS}
                for m, r in rows.items()
            }
            for g in ("self", "cross")
        }
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({"results": res}))
        return Outcome(name, str(tmp_path / name), "done", result=str(tmp_path / name))

    outcomes = {"eval_baselines": folder("b", {"VLM+Bert CosSim": 1.0})}
    for m in scale.models:
        outcomes[f"eval_fit_{m}_s0"] = folder(
            m, {f"x/{m} + MNN": 0.4, f"x/{m} + MCF": 0.9}
        )
    tables = matching.render_many_to_one(outcomes, scale, 1)
    written = {p.name for p in registry.write_tables(tmp_path / "o", tables, {})}
    assert {"figure_many_to_one.png", "figure_many_to_one.md"} <= written
    png = (tmp_path / "o" / "figure_many_to_one.png").read_bytes()
    assert png.startswith(b"\x89PNG")
    md = (tmp_path / "o" / "figure_many_to_one.md").read_text()
    assert "| Ours H DGSA (demo) + MCF | 0.900 | 0.900 |" in md
    assert "| VLM+Bert CosSim | 1.000 | 1.000 |" in md and "self 7, cross 7" in md
    doc = json.loads((tmp_path / "o" / "figure_many_to_one.json").read_text())
    assert doc["files"] == ["figure_many_to_one.png"]  # no bytes, no paths


def test_estimates_read_recorded_runs_and_add_the_measured_validation_share(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(common, "RESULTS", tmp_path)
    monkeypatch.setattr(common, "training_rate", lambda model, threads: 100.0)
    common.recorded_walls.cache_clear()
    scale = common.SCALES["demo"]
    train_h = common.TRAIN_PAIRS["demo", "f2s"] * scale.epochs / 100.0 / 3600
    fit, basis = common.fit_estimate("fit_h_ffn_s0", scale, "f2s")
    assert fit == pytest.approx(train_h) and "validation not included" in basis
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "notes.json").write_text("[1, 2]")  # not a table: passed
    (tmp_path / "demo" / "bad.json").write_text("{")
    table = {
        "jobs": {
            "fit_h_dgsa_s0": {"status": "done", "wall_s": 3 * 3600 * train_h},
            "eval_fit_h_dgsa_s0": {"status": "cached", "wall_s": 36.0},
            "fit_h_tgnn_s0": {"status": "failed", "wall_s": None},
        }
    }
    (tmp_path / "demo" / "table_03.json").write_text(json.dumps(table))
    common.recorded_walls.cache_clear()
    try:
        own, basis = common.fit_estimate("fit_h_dgsa_s0", scale, "f2s")
        assert own == pytest.approx(3 * train_h) and basis.startswith("measured")
        other, basis = common.fit_estimate("fit_h_ffn_s0", scale, "f2s")
        assert other == pytest.approx(3 * train_h)  # training x the measured 3.0
        assert "x 3.0 for validation" in basis and "extrapolated" not in basis
        paper_h, basis = common.fit_estimate("fit_h_dgsa_s0", common.SCALES["paper"],
                                             "f2s")  # fmt: skip
        assert "extrapolated" in basis
        ev = common.eval_job("eval_fit_h_dgsa_s0", "fit_h_dgsa_s0", scale)
        assert ev.hours == pytest.approx(0.01) and ev.basis.startswith("measured")
    finally:
        common.recorded_walls.cache_clear()
