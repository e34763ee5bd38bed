"""Tables 11 (S2S with the F2S model fine-tuned) and 12 (trained on all data) as
plans, for Ours L and H DGSA. Each row's gain is over the same model trained the
usual way, evaluated in the same plan: Table 11's over an S2S-only fit (that of
Table 8), Table 12's over the F2S fit (Tables 3-5) and the S2S-only fit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sga.pipelines.jobs import REF, Job, Outcome
from sga.pipelines.plans.common import (
    DGSA,
    Scale,
    eval_job,
    fit_job,
    intervals,
    model_metrics,
    read_group,
)
from sga.pipelines.plans.matching import GROUPS, MODEL_ROWS, S2S_GROUP
from sga.report import paper_numbers as paper

MODELS = {m: MODEL_ROWS[m][0] for m in DGSA}  # model -> the paper's row
F2S_ALLOCATOR = "MCF"  # the paper's allocator of Table 12's F2S rows (S2S: MNN)


def _fits(scale: Scale, seed: int, model: str) -> dict[str, Job]:
    """A model's F2S fit, its S2S-only fit (Table 8's), its fine-tuned S2S fit."""
    f2s = fit_job(f"fit_{model}_s{seed}", scale.models[model], seed, scale)
    init = ("--model.init_args.init_from", REF + f2s.name)
    s2s, ft = scale.s2s[model], scale.finetune[model]
    return {
        "f2s": f2s,
        "s2s": fit_job(f"fit_{model}_s2s_s{seed}", s2s, seed, scale, task="s2s"),
        "ft": fit_job(f"fit_{model}_ft_s2s_s{seed}", ft, seed, scale, init, task="s2s"),
    }


def finetune_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Per seed: L and H's F2S, S2S-only and fine-tuned fits, one S2S evaluation
    of the last two."""
    jobs = []
    for seed in range(seeds):
        ckpts = []
        for model, label in MODELS.items():
            fits = _fits(scale, seed, model)
            jobs += fits.values()
            ckpts += [
                (fits["s2s"].name, f"{label} ({scale.name})"),
                (fits["ft"].name, f"{label} ({scale.name}), fine-tuned"),
            ]
        extra = ("--task", "s2s")
        jobs.append(
            eval_job(f"eval_s2s_ft_s{seed}", None, scale, extra=extra, named=ckpts)
        )
    return jobs


def joint_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Per seed: L and H fitted on all training data and evaluated on every
    group, beside their F2S evaluations and Table 11's S2S-only rows."""
    jobs = finetune_jobs(scale, seeds)
    for seed in range(seeds):
        ckpts = []
        for model, label in MODELS.items():
            configs = scale.joint[model]
            fit = fit_job(
                f"fit_{model}_joint_s{seed}", configs, seed, scale, task="all"
            )
            f2s = f"fit_{model}_s{seed}"
            jobs += [fit, eval_job(f"eval_{f2s}", f2s, scale)]  # Tables 3-5's
            ckpts.append((fit.name, f"{label} ({scale.name}), all data"))
        extra = ("--task", "all")
        jobs.append(
            eval_job(f"eval_joint_s{seed}", None, scale, extra=extra, named=ckpts)
        )
    return jobs


def _metrics(groups: Sequence[dict], method: str) -> dict[str, list]:
    """Each metric of `method` per seed (`groups`: one group's results per seed)."""
    return {k: [g[method][k] for g in groups] for k in paper.METRIC_KEYS}


def _gain(ours: dict[str, list], base: dict[str, list]) -> dict[str, float]:
    return {
        k: round(float(np.mean(ours[k]) - np.mean(base[k])), 4)
        for k in paper.METRIC_KEYS
    }


def _row(method: str, group: str, ours: dict, base: dict, ref, ref_base) -> dict:
    return {
        "method": method,
        "group": group,
        **intervals(ours),
        "per_seed": ours,
        "gain": _gain(ours, base),
        "paper": None if ref is None else dict(zip(paper.METRIC_KEYS, ref)),
        "paper_gain": None
        if ref is None or ref_base is None
        else {k: round(a - b, 4) for k, a, b in zip(paper.METRIC_KEYS, ref, ref_base)},
    }


def _md(title: str, note: str, rows: list[dict], seeds: int) -> str:
    lines = [
        f"### {title}\n\n{note} Seeds: {seeds} (mean [95 % t-interval]); gain: "
        "the difference of the means.\n\n",
        "| Method | Test group | Acc | Pr | Re | F1 | F1 gain | paper F1 "
        "| paper gain |\n",
        "|---|---|---|---|---|---|---|---|---|\n",
    ]
    for r in rows:
        p = "—" if r["paper"] is None else f"{r['paper']['f1']:.3f}"
        pg = "—" if r["paper_gain"] is None else f"{r['paper_gain']['f1']:+.3f}"
        lines.append(
            f"| {r['method']} | {r['group']} | {r['accuracy']} | {r['precision']} "
            f"| {r['recall']} | {r['f1']} | {r['gain']['f1']:+.3f} | {p} | {pg} |\n"
        )
    return "".join(lines)


def render_finetune(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 11: the fine-tuned S2S rows and their gain over S2S-only fits."""
    res = [read_group(outcomes[f"eval_s2s_ft_s{s}"], S2S_GROUP) for s in range(seeds)]
    rows = []
    for label in MODELS.values():
        name = f"{label} + MNN"
        ours = _metrics(res, f"{label} ({scale.name}), fine-tuned + MNN")
        base = _metrics(res, f"{label} ({scale.name}) + MNN")
        ref, ref_base = paper.S2S_FINETUNED[name], paper.S2S_MATCHING[name]
        method = f"{name} ({scale.name}), fine-tuned from F2S"
        rows.append(_row(method, "S2S", ours, base, ref, ref_base))
    title = "Table 11: S2S matching with the F2S models fine-tuned"
    note = (
        f"`python -m sga.experiments run 11 --scale {scale.name}`: each model's F2S "
        "fit (Tables 3-5) trained on S2S pairs (`init_from`), against the same "
        "model trained on S2S pairs only (Table 8's fit)."
    )
    return {"11": (_md(title, note, rows, seeds), {"title": title, "rows": rows})}


def _seeds(outcomes: dict[str, Outcome], job: str, group: str, seeds: int) -> list:
    """`group`'s results of evaluation `job` (``{s}``: the seed) per seed."""
    return [read_group(outcomes[job.format(s=s)], group) for s in range(seeds)]


def render_joint(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 12: the all-data rows and their gain over the usual fits."""
    rows = []
    for model, label in MODELS.items():
        for group in (*GROUPS, S2S_GROUP):
            alloc = "MNN" if group == S2S_GROUP else F2S_ALLOCATOR
            name = f"{label} + {alloc}"
            joint = _seeds(outcomes, "eval_joint_s{s}", group, seeds)
            ours = _metrics(joint, f"{label} ({scale.name}), all data + {alloc}")
            if group == S2S_GROUP:  # the S2S-only fit, evaluated for Table 11
                s2s = _seeds(outcomes, "eval_s2s_ft_s{s}", group, seeds)
                base = _metrics(s2s, f"{label} ({scale.name}) + MNN")
                ref_base = paper.S2S_MATCHING[name]
            else:  # each seed's F2S fit: its one checkpoint row with `alloc`
                f2s = _seeds(outcomes, f"eval_fit_{model}_s{{s}}", group, seeds)
                base = {
                    k: [model_metrics({group: g}, group, alloc)[k] for g in f2s]
                    for k in paper.METRIC_KEYS
                }
                ref_base = paper.MATCHING[group][name]
            ref = paper.JOINT[name][group]
            method = f"{name} ({scale.name}), all data"
            rows.append(_row(method, group, ours, base, ref, ref_base))
    title = "Table 12: the models trained on all training data"
    note = (
        f"`python -m sga.experiments run 12 --scale {scale.name}`: L and H DGSA "
        "trained on F2S and S2S pairs together (`--data.task=all`; the default "
        "synthetic set has no open-vocabulary training pairs, the paper's "
        "ScanNet-SG-GPT training set: that part of the paper's data is missing "
        "here), gain over the F2S fit (Tables 3-5) and the S2S-only fit (Table 8)."
    )
    return {"12": (_md(title, note, rows, seeds), {"title": title, "rows": rows})}
