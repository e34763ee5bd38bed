"""Table 8 (subscan-to-subscan matching), the S2S radar figure and the S2S
accuracy / F1 over overlap figure as one plan: every model fitted on the S2S
task, and per seed one ``python -m sga.evaluate --task s2s`` of all of them
(with the zero-shot baselines on seed 0), which also draws both figures.
"""

from __future__ import annotations

from pathlib import Path

from sga.data.errors import DataError
from sga.pipelines.jobs import Job, Outcome
from sga.pipelines.plans.common import (
    Scale,
    eval_job,
    fit_job,
    metric_row,
    metrics_table_md,
    read_group,
)
from sga.pipelines.plans.matching import MODEL_ROWS, S2S_GROUP, method_name
from sga.report import paper_numbers as paper

FIGURES = {  # figure -> (the PNG sga.evaluate draws, its title)
    "radar_s2s": ("radar.png", "S2S radar"),
    "overlap": ("s2s_overlap.png", "S2S accuracy and F1 over the overlap ratio"),
}


def s2s_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Per seed: an S2S fit of every model and one evaluation of all of them."""
    jobs = []
    for seed in range(seeds):
        named = []
        for model, configs in scale.s2s.items():
            fit = fit_job(f"fit_{model}_s2s_s{seed}", configs, seed, scale, task="s2s")
            jobs.append(fit)
            named.append((fit.name, method_name(model, scale)))
        ev = eval_job(
            f"eval_s2s_s{seed}",
            None,
            scale,
            baselines=seed == 0,
            extra=("--task", "s2s"),
            named=named,
        )
        jobs.append(ev)
    return jobs


def render_s2s(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 8 (MNN rows, as the paper's) and the two figures of seed 0."""
    res = [read_group(outcomes[f"eval_s2s_s{s}"], S2S_GROUP) for s in range(seeds)]
    models = {method_name(m, scale) for m in scale.s2s}
    rows = []
    for method, m in res[0].items():  # the baselines (seed 0 only: deterministic)
        if method.rsplit(" + ", 1)[0] not in models:
            ref = paper.S2S_MATCHING.get(paper.ROW_OF_METHOD.get(method, method))
            rows.append(metric_row(method, {k: [m[k]] for k in paper.METRIC_KEYS}, ref))
    for model, (label, _) in MODEL_ROWS.items():
        shown = f"{method_name(model, scale)} + MNN"
        values = {k: [r[shown][k] for r in res] for k in paper.METRIC_KEYS}
        name = label if model == "sgreg" else f"{label} + MNN"
        rows.append(metric_row(shown, values, paper.S2S_MATCHING.get(name)))
    note = (
        f"`python -m sga.experiments run 08 --scale {scale.name}`: S2S test F1, each "
        "model fitted on S2S pairs (its F2S configs with `--data.task=s2s`), MNN "
        "with its checkpoint's parameters; baselines' thresholds tuned on "
        "validation (`paper` protocol)."
    )
    title = "Table 8: subscan-to-subscan matching"
    out = {
        "08": (
            metrics_table_md(title, rows, seeds, note),
            {"title": title, "rows": rows},
        )
    }
    folder = Path(outcomes["eval_s2s_s0"].result or "")
    for figure, (png, caption) in FIGURES.items():
        if not (folder / png).is_file():
            raise DataError("the evaluation drew no such figure", path=folder / png)
        name = f"figure_{figure}.png"
        md = (
            f"### Figure: {caption}\n\n`python -m sga.experiments run {figure} "
            f"--scale {scale.name}`: drawn by `python -m sga.evaluate --task s2s` "
            "from the S2S fits of Table 8 (seed 0).\n\n"
            f"![{caption}]({name})\n"
        )
        out[figure] = (md, {"title": caption, "files": {name: str(folder / png)}})
    return out
