"""Tables 3-5 (F2S matching per test group), Table 10 (feature sources) and the
F2S radar figure as plans: every model's fits and their evaluations.
"""

from __future__ import annotations

import io
from pathlib import Path

from sga.data.errors import DataError
from sga.pipelines.jobs import Job, Outcome
from sga.pipelines.plans.common import (
    Scale,
    eval_job,
    fit_job,
    metric_row,
    metrics_table_md,
    model_metrics,
    read_results,
)
from sga.report import paper_numbers as paper

GROUPS = {"self": "03", "cross": "04", "open_vocab": "05"}  # group -> table
GROUP_TITLES = {
    "self": "Matching, self-scan group (simple)",
    "cross": "Matching, cross-scan group (medium)",
    "open_vocab": "Matching, open-vocabulary test set (difficult)",
}
# model -> (the paper's row name, the allocators whose rows it gives)
MODEL_ROWS = {
    "l_tgnn": ("Ours L T-GNN", ("MNN",)),
    "l_dgsa": ("Ours L DGSA", ("MNN", "MCF")),
    "h_ffn": ("Ours H FFN", ("MNN",)),
    "h_tgnn": ("Ours H T-GNN", ("MNN",)),
    "h_dgsa": ("Ours H DGSA", ("MNN", "MCF")),
    "sgreg": ("SG-Reg", ("MNN",)),
}
S2S_GROUP = "subscan"  # sga.evaluate's name of the S2S test group
FEATURE_SETS = {  # Table 10: overlay -> the paper's feature label
    "vl": "f_vl",
    "vl_t": "f_vl + f_t",
    "vl_g": "f_vl + f_g",
    "vl_t_g": "f_vl + f_t + f_g",
}


def method_name(model: str, scale: Scale) -> str:
    """A model's method name in an evaluation (``--name``): the paper's row
    (SG-Reg's ours is "-style"), the scale."""
    label = MODEL_ROWS[model][0] + ("-style" if model == "sgreg" else "")
    return f"{label} ({scale.name})"


def matching_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Tables 3-5: every model of the paper's ablation variants, per seed, each
    evaluated alone, and the zero-shot baselines evaluated once."""
    jobs = [eval_job("eval_baselines", None, scale, baselines=True)]
    for model, configs in scale.models.items():
        for seed in range(seeds):
            fit = f"fit_{model}_s{seed}"
            jobs += [
                fit_job(fit, configs, seed, scale),
                eval_job(f"eval_{fit}", fit, scale),
            ]
    return jobs


def feature_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Table 10: L and H DGSA with each feature set (``configs/ablation``)."""
    jobs = []
    for model in ("l_dgsa", "h_dgsa"):
        for overlay in FEATURE_SETS:
            for seed in range(seeds):
                configs = (*scale.models[model], f"ablation/{overlay}.yaml")
                fit = f"fit_{model}_{overlay}_s{seed}"
                jobs += [
                    fit_job(fit, configs, seed, scale),
                    eval_job(f"eval_{fit}", fit, scale),
                ]
    return jobs


def render_matching(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Tables 3-5 from :func:`matching_jobs`' outcomes: `{number: (md, json)}`."""
    base = read_results(outcomes["eval_baselines"])
    evals = {
        (model, s): read_results(outcomes[f"eval_fit_{model}_s{s}"])
        for model in scale.models
        for s in range(seeds)
    }
    out = {}
    for group, number in GROUPS.items():
        title = f"Table {int(number)}: {GROUP_TITLES[group]}"
        if group not in base:  # e.g. a dataset without an open-vocabulary set
            why = f"not measured: the test data has no {group} group"
            out[number] = (f"### {title}\n\n{why}.\n", {"title": title, "missing": why})
            continue
        rows = []
        for method, m in base[group].items():
            values = {k: [m[k]] for k in paper.METRIC_KEYS}
            row = paper.MATCHING[group].get(paper.ROW_OF_METHOD.get(method, method))
            rows.append(metric_row(method, values, row))
        for model, (label, allocs) in MODEL_ROWS.items():
            for alloc in allocs:
                values = {
                    k: [
                        model_metrics(evals[model, s], group, alloc)[k]
                        for s in range(seeds)
                    ]
                    for k in paper.METRIC_KEYS
                }
                name = label if model == "sgreg" else f"{label} + {alloc}"
                shown = f"{name}-style" if model == "sgreg" else name
                shown += f" ({scale.name})"
                rows.append(metric_row(shown, values, paper.MATCHING[group].get(name)))
        note = (
            f"`python -m sga.experiments run {number} --scale {scale.name}`: "
            "test F1 under the `paper` protocol (baselines' thresholds tuned on "
            "validation, the models' allocators their checkpoints' own). One fit "
            "gives a model's MNN and MCF rows."
        )
        out[number] = (
            metrics_table_md(title, rows, seeds, note),
            {"title": title, "rows": rows},
        )
    return out


def render_many_to_one(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """The many-to-one figure (``figure_many_to_one.png``): recall on the frame
    nodes that share a scan node, of the baselines and of every model's seed-0
    MNN and MCF rows, per F2S test group (the evaluations of Tables 3-5)."""
    from sga.report.plots import many_to_one_plot

    evals = {"": read_results(outcomes["eval_baselines"])}
    evals |= {m: read_results(outcomes[f"eval_fit_{m}_s0"]) for m in scale.models}
    recall: dict[str, dict[str, float]] = {}
    samples: dict[str, int] = {}
    for model, res in evals.items():
        for group in GROUPS:
            for method, m in res.get(group, {}).items():
                if not m.get("m2o_n_samples"):
                    continue
                if model:  # a checkpoint's row: its method name, its allocator
                    method = (
                        f"{method_name(model, scale)} + {method.rsplit(' + ', 1)[1]}"
                    )
                recall.setdefault(group, {})[method] = float(m["m2o_recall"])
                samples[group] = int(m["m2o_n_samples"])
    if not recall:
        raise DataError(
            "no many-to-one samples in the evaluations",
            path=outcomes["eval_baselines"].result,
        )
    png = io.BytesIO()
    many_to_one_plot(recall, png)
    lines = [
        "### Figure: recall on many-to-one nodes\n\n"
        f"`python -m sga.experiments run many_to_one --scale {scale.name}`: the "
        "frame nodes that observe a scan node together with another frame node "
        "(the paper's many-to-one illustration, the case MCF exists for), "
        "samples per group: "
        + ", ".join(f"{g} {n}" for g, n in samples.items())
        + "; the evaluations of Tables 3-5 (seed 0).\n\n"
        "![recall on many-to-one nodes](figure_many_to_one.png)\n\n"
        "| Method | " + " | ".join(recall) + " |\n|---|" + "---|" * len(recall) + "\n"
    ]
    methods = list(dict.fromkeys(m for g in recall.values() for m in g))
    for name in methods:
        cells = [recall[g].get(name) for g in recall]
        lines.append(
            f"| {name} | "
            + " | ".join("—" if c is None else f"{c:.3f}" for c in cells)
            + " |\n"
        )
    doc = {
        "title": "Recall on many-to-one nodes",
        "recall": recall,
        "samples": samples,
        "files": {"figure_many_to_one.png": png.getvalue()},  # drawn here
    }
    return {"many_to_one": ("".join(lines), doc)}


def render_features(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 10 (cross-scan group, MNN rows) from :func:`feature_jobs`' outcomes."""
    rows = []
    for model, label in (
        ("l_dgsa", "Ours L DGSA + MNN"),
        ("h_dgsa", "Ours H DGSA + MNN"),
    ):
        for overlay, feats in FEATURE_SETS.items():
            res = [
                read_results(outcomes[f"eval_fit_{model}_{overlay}_s{s}"])
                for s in range(seeds)
            ]
            values = {
                k: [model_metrics(r, "cross", "MNN")[k] for r in res]
                for k in paper.METRIC_KEYS
            }
            name = f"{label}, {feats}"
            rows.append(
                metric_row(f"{name} ({scale.name})", values, paper.FEATURES.get(name))
            )
    note = (
        f"`python -m sga.experiments run 10 --scale {scale.name}`: cross-scan test F1, "
        "modality dropout off (configs/ablation)."
    )
    title = "Table 10: matching with different feature sources (cross-scan)"
    return {
        "10": (
            metrics_table_md(title, rows, seeds, note),
            {"title": title, "rows": rows},
        )
    }


def radar_jobs(scale: Scale, seeds: int) -> list[Job]:
    """The F2S radar plot: one evaluation of every model's seed-0 fit (the fits of
    :func:`matching_jobs`, shared), which draws the learned methods."""
    fits = [fit_job(f"fit_{m}_s0", c, 0, scale) for m, c in scale.models.items()]
    named = [(f.name, method_name(m, scale)) for f, m in zip(fits, scale.models)]
    return [*fits, eval_job("eval_radar_f2s", None, scale, named=named)]


def render_radar(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """The radar figure (``figure_radar_f2s.png``) and a page that shows it."""
    folder = Path(outcomes["eval_radar_f2s"].result or "")
    png = folder / "radar.png"
    if not png.is_file():
        raise DataError("the evaluation drew no radar plot", path=png)
    md = (
        "### Figure: F2S radar (cross-scan group)\n\n"
        f"`python -m sga.experiments run radar --scale {scale.name}`: accuracy, F1, "
        "parameters, training time per epoch and ms per pair of every learned "
        "model (seed 0), drawn by `python -m sga.evaluate`.\n\n"
        "![F2S radar](figure_radar_f2s.png)\n"
    )
    doc = {"title": "F2S radar", "files": {"figure_radar_f2s.png": str(png)}}
    return {"radar": (md, doc)}
