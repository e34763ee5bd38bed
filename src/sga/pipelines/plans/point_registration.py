"""Tables 9, 13 and 14 (point-cloud registration) as plans: a mini ScanNet-SG
built from real scans by ``python -m sga.build`` (Table 9 is the quality of its
scan-to-scan registration), ``python -m sga.evaluate_registration`` of its
cross-scan F2S pairs guided by the H DGSA + MCF fit's matches (Table 13), and of
partial subscans cut from the same scans guided by the H DGSA S2S fit's MNN
matches (Table 14), as the paper's are.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from sga.data.errors import DataError
from sga.metrics.registration import SUCCESS_THRESHOLDS
from sga.pipelines.jobs import OUT, REF, Job, Outcome
from sga.pipelines.plans.common import Scale, fit_job, read_group, read_job_results
from sga.pipelines.plans.matching import S2S_GROUP, method_name
from sga.report import paper_numbers as paper

BUILD = "build_scannet"
MODEL = "h_dgsa"  # the paper registers with Ours H DGSA + MCF's matches
GROUP = "cross"  # Table 13's pairs: cross-scan frames (the paper's "Cross Scan")
S2S_TRIALS = 10  # Table 14's subscan pairs (about 30 s each on two cores)
QUALITY = {"fitness": "fitness", "rmse_cm": "inlier_rmse", "overlap": "overlap"}
NOT_RUN = {  # the paper's rows that cannot run here, and why
    "One2One GeoTrans": "GeoTransformer is not on the package index (no wheel; "
    "its extensions build with CUDA), so it cannot be installed here",
}


def _registration_job(
    name: str, pairs: tuple[str, ...], fit: Job, allocator: str, scale: Scale
) -> Job:
    """``sga.evaluate_registration`` of the pairs its `pairs` arguments name,
    guided by fit `fit`'s matches (named as the paper's H DGSA row)."""
    argv = (
        *pairs, "--ckpt", REF + fit.name, "--name", method_name(MODEL, scale),
        "--allocator", allocator, "--out", OUT,
    )  # fmt: skip
    module = "sga.evaluate_registration"
    return Job(name, module, argv, "run", scale.eval_resources)


def registration_jobs(scale: Scale, seeds: int) -> list[Job]:
    """The build of `scale.scans`, the seed-0 H DGSA fit, one registration run.

    The registration table is not a headline result: one seed (the table says
    so), whatever `seeds` asks of the others.
    """
    fit = fit_job(f"fit_{MODEL}_s0", scale.models[MODEL], 0, scale)
    build = Job(
        BUILD, "sga.build", ("--scans", scale.scans, "--out", OUT), "run",
        replace(scale.eval_resources, gpus=0),  # geometry only
    )  # fmt: skip
    pairs = ("--data", REF + BUILD, "--groups", GROUP)
    return [
        fit,
        build,
        _registration_job("eval_registration_f2s", pairs, fit, "mcf", scale),
    ]


def _stats(values: list[float]) -> tuple[float, float]:
    return float(np.mean(values)), float(np.median(values))


def render_scan_quality(outcome: Outcome, scale: Scale) -> tuple[str, dict]:
    """Table 9 from the build's report: mean and median over the registered
    scans of fitness, RMSE and overlap at each threshold."""
    scans = read_job_results(outcome, "build_report.json", "scans")
    reg = {
        s: v["registration_to_00"]
        for s, v in scans.items()
        if "registration_to_00" in v
    }
    if not reg:
        raise DataError(
            "the build registered no scan to a _00 scan (Table 9 needs a room "
            "with two scans)",
            path=outcome.result,
        )
    rows = []
    for thr, ref in paper.SCAN_REGISTRATION.items():
        q = [r["quality"][str(thr)] for r in reg.values()]
        row: dict[str, Any] = {"threshold_m": thr, "paper": ref}
        for name, key in QUALITY.items():
            scale_by = 100.0 if name == "rmse_cm" else 1.0
            row[name] = _stats([v[key] * scale_by for v in q])
        rows.append(row)
    title = "Table 9: registration performance for cross-scan matching"
    md = [
        f"### {title}\n\n`python -m sga.experiments run 09 --scale {scale.name}`: "
        f"`python -m sga.build` of {scale.scans} registers every scan to its "
        f"room's `_00` scan (FPFH + RANSAC + ICP); {len(reg)} registered "
        f"scan(s): {', '.join(sorted(reg)) or 'none'} (the paper: every "
        "ScanNet rescan). Ours (mean / median), the paper's in brackets.\n\n",
        "| THR | Fitness | RMSE (cm) | OR |\n|---|---|---|---|\n",
    ]
    for r in rows:
        cells = [
            f"{r[n][0]:.3f} / {r[n][1]:.3f} "
            f"({r['paper'][n][0]:.3f} / {r['paper'][n][1]:.3f})"
            for n in QUALITY
        ]
        md.append(f"| {r['threshold_m']:.2f} m | " + " | ".join(cells) + " |\n")
    return "".join(md), {"title": title, "scans": sorted(reg), "rows": rows}


def s2s_registration_jobs(scale: Scale, seeds: int) -> list[Job]:
    """The seed-0 H DGSA S2S fit (Table 8's) and one registration run of
    :data:`S2S_TRIALS` subscan pairs cut from `scale.scans`."""
    fit = fit_job(f"fit_{MODEL}_s2s_s0", scale.s2s[MODEL], 0, scale, task="s2s")
    pairs = ("--subscans-of", scale.scans, "--trials", str(S2S_TRIALS))
    return [fit, _registration_job("eval_registration_s2s", pairs, fit, "mnn", scale)]


def render_registration_table(
    outcome: Outcome,
    scale: Scale,
    group: str,
    paper_rows: dict[str, tuple[paper.Registration, float]],
    title: str,
    setting: str,
) -> tuple[str, dict]:
    """A registration table (SR, RRE, RTE per threshold, time) of `group`'s rows
    of a registration run, the paper's `paper_rows` beside."""
    res = read_group(outcome, group, "registration.json", "groups")
    keys = [f"{t:g}m_{r:g}deg" for t, r in SUCCESS_THRESHOLDS]
    rows = []
    for label, m in res["rows"].items():
        ref = (
            None
            if label.startswith("GT pairs")
            else paper_rows.get(label.rsplit(" + ", 1)[-1])
        )
        rows.append(
            {
                "method": label,
                "ours": [[m[f"{s}@{k}"] for s in ("sr", "rre", "rte")] for k in keys],
                "time_s": m["time_s"],
                "failed": m["failed"],
                "n": m["n"],
                "paper": None
                if ref is None
                else {"thresholds": ref[0], "time_s": ref[1]},
            }
        )
    for method, why in NOT_RUN.items():
        ref = paper_rows[method]
        rows.append(
            {
                "method": f"Our Matched Instances + {method}",
                "ours": None,
                "not_run": why,
                "paper": {"thresholds": ref[0], "time_s": ref[1]},
            }
        )

    def cell(v: float | None, digits: int) -> str:
        return "—" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"

    head = " | ".join(
        f"SR ≤{t:g} m,{r:g}° | RRE (°) | RTE (m)" for t, r in SUCCESS_THRESHOLDS
    )
    md = [
        f"### {title}\n\n{setting.format(n=res['n_pairs'])} Instance pairs of the "
        "ground truth too (an upper bound, no paper row); time per pair on this "
        "machine's CPU. Each cell: ours (the paper's).\n\n",
        f"| Correspondence method | {head} | Time (s) |\n",
        "|---|" + "---|" * (3 * len(keys) + 1) + "\n",
    ]
    for r in rows:
        p = r["paper"]
        cells = []
        for i in range(len(keys)):
            for j, d in enumerate((3, 2, 3)):
                ours = "not run" if r["ours"] is None else cell(r["ours"][i][j], d)
                cells.append(
                    ours if p is None else f"{ours} ({p['thresholds'][i][j]:.{d}f})"
                )
        t = "not run" if r["ours"] is None else cell(r["time_s"], 2)
        cells.append(t if p is None else f"{t} ({p['time_s']:.2f})")
        md.append(f"| {r['method']} | " + " | ".join(cells) + " |\n")
    md += [f"\n{r['method']}: {r['not_run']}.\n" for r in rows if r["ours"] is None]
    return "".join(md), {"title": title, "n_pairs": res["n_pairs"], "rows": rows}


def render_registration(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Tables 9 and 13 from :func:`registration_jobs`' outcomes."""
    setting = (
        f"`python -m sga.experiments run 13 --scale {scale.name}`: "
        "`python -m sga.evaluate_registration` on the {n} cross-scan "
        f"frame-to-scan pairs of the build of {scale.scans} (the paper: 15,596 "
        "pairs of test scenes 600-625), guided by the matches of the seed-0 "
        f"Ours H DGSA + MCF fit ({scale.name}), one seed."
    )
    title = "Table 13: F2S point-cloud registration under RTE / RRE thresholds"
    return {
        "09": render_scan_quality(outcomes[BUILD], scale),
        "13": render_registration_table(
            outcomes["eval_registration_f2s"],
            scale,
            GROUP,
            paper.REGISTRATION_F2S,
            title,
            setting,
        ),
    }


def render_s2s_registration(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 14 from :func:`s2s_registration_jobs`' outcome."""
    setting = (
        f"`python -m sga.experiments run 14 --scale {scale.name}`: "
        "`python -m sga.evaluate_registration --subscans-of` on {n} pairs of "
        f"partial subscans cut from the scans of {scale.scans} (crops, viewpoints, "
        "dropouts; subscan A moved by a random motion; the paper: 708 subscan "
        "pairs of test scenes 600-625), guided by the MNN matches of the seed-0 "
        f"Ours H DGSA S2S fit ({scale.name}, Table 8's), one seed. Both subscans "
        "of a pair come from one scan, so their points coincide where they "
        "overlap: registration is easier here than between two scans."
    )
    title = "Table 14: S2S point-cloud registration under RTE / RRE thresholds"
    return {
        "14": render_registration_table(
            outcomes["eval_registration_s2s"],
            scale,
            S2S_GROUP,
            paper.REGISTRATION_S2S,
            title,
            setting,
        )
    }
