"""Tables 6 and 7 (scene retrieval) as a plan: a CLS module per model, started
from that model's fit and frozen, and one ``python -m sga.evaluate_retrieval`` of
both models per seed on the cross-scan (medium) test set, as the paper's are.
"""

from __future__ import annotations

import numpy as np

from sga.metrics.intervals import format_interval
from sga.pipelines.jobs import OUT, REF, Job, Outcome
from sga.pipelines.plans.common import Scale, fit_job, read_job_results
from sga.report import paper_numbers as paper
from sga.report.tables import rerank_label

MODELS = {"l_dgsa": "Ours L", "h_dgsa": "Ours H"}  # model -> the paper's name
KS = (1, 5, 10, 20)  # Table 6's Recall@K


def retrieval_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Per seed: each model's fit, its CLS fit, and one evaluation of both."""
    jobs = []
    for seed in range(seeds):
        refs: dict[str, list[str]] = {"align": [], "retrieval": [], "names": []}
        for model, name in MODELS.items():
            fit = f"fit_{model}_s{seed}"
            cls = f"fit_retrieval_{model}_s{seed}"
            init = ("--model.init_args.init_from", REF + fit)
            freeze = ("--model.init_args.freeze_encoder=true",)
            jobs += [
                fit_job(fit, scale.models[model], seed, scale),
                fit_job(cls, scale.retrieval, seed, scale, (*init, *freeze)),
            ]
            refs["align"].append(REF + fit)
            refs["retrieval"].append(REF + cls)
            refs["names"].append(name)
        argv = (
            "--out",
            OUT,
            *scale.eval_args,
            "--groups",
            "cross",
            "--ks",
            *(str(k) for k in KS[1:]),
            "--align-ckpt",
            *refs["align"],
            "--retrieval-ckpt",
            *refs["retrieval"],
            "--names",
            *refs["names"],
        )
        resources = scale.eval_resources
        jobs.append(
            Job(
                f"eval_retrieval_s{seed}",
                "sga.evaluate_retrieval",
                argv,
                "run",
                resources,
            )
        )
    return jobs


def render_retrieval(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Tables 6 (CLS Recall@K) and 7 (reranked Recall@1, time) from
    :func:`retrieval_jobs`' outcomes."""
    res = [
        read_job_results(outcomes[f"eval_retrieval_s{s}"], "retrieval.json")
        for s in range(seeds)
    ]
    first = res[0][MODELS["h_dgsa"]]
    setting = (
        f"Cross-scan (medium) test queries: {first['queries']} frames against a "
        f"database of {first['database']} scan graphs (one per test room); time "
        "per query on this machine's CPU (the paper's: a GPU). "
        f"Seeds: {seeds} (mean [95 % t-interval])."
    )
    rows6, rows7 = [], []
    for name in MODELS.values():
        recall = {k: [r[name]["recall"][str(k)] for r in res] for k in KS}
        ref = paper.RETRIEVAL_AT_K[name]
        rows6.append(
            {
                "method": f"{name} ({scale.name})",
                **{f"recall@{k}": format_interval(v) for k, v in recall.items()},
                "per_seed": {f"recall@{k}": v for k, v in recall.items()},
                "paper": {f"recall@{k}": ref[k] for k in KS},
                "diff@1": round(float(np.mean(recall[1])) - ref[1], 4),
            }
        )
        for i, row in enumerate(res[0][name]["rerank"]):
            label = rerank_label(name, row)
            r1 = [r[name]["rerank"][i]["recall@1"] for r in res]
            ms = [r[name]["rerank"][i]["ms_per_query"] for r in res]
            p_r1, p_s = paper.RERANK[label]
            rows7.append(
                {
                    "method": label.replace(name, f"{name} ({scale.name})", 1),
                    "recall@1": format_interval(r1),
                    "time_s": f"{np.mean(ms) / 1e3:.3f}",
                    "per_seed": {"recall@1": r1, "ms_per_query": ms},
                    "paper": {"recall@1": p_r1, "time_s": p_s},
                    "diff": round(float(np.mean(r1)) - p_r1, 4),
                }
            )
    cmd = f"`python -m sga.experiments run 06 07 --scale {scale.name}`"
    t6 = "Table 6: retrieval accuracy of the global scene descriptors"
    md6 = [
        f"### {t6}\n\n{cmd}: Recall@K of the CLS embedding alone. {setting}\n\n",
        "| Method | " + " | ".join(f"Recall@{k}" for k in KS),
        " | paper | Recall@1 − paper |\n|---|" + "---|" * (len(KS) + 2) + "\n",
    ]
    for r in rows6:
        ref = " / ".join(f"{r['paper'][f'recall@{k}']:.2f}" for k in KS)
        cells = " | ".join(r[f"recall@{k}"] for k in KS)
        md6.append(f"| {r['method']} | {cells} | {ref} | {r['diff@1']:+.3f} |\n")
    t7 = "Table 7: correct scene graph retrieval and time per query"
    md7 = [
        f"### {t7}\n\n{cmd}: Recall@1 after matching every database graph "
        "(baseline) or the CLS Top-K reranked by the matching score (direct) or "
        f"by it times the embeddings' cosine (weighted). {setting}\n\n",
        "| Method | Recall@1 | Time (s) | paper Recall@1 | paper time (s) "
        "| Recall@1 − paper |\n|---|---|---|---|---|---|\n",
    ]
    for r in rows7:
        p = r["paper"]
        md7.append(
            f"| {r['method']} | {r['recall@1']} | {r['time_s']} | "
            f"{p['recall@1']:.2f} | {p['time_s']:.3f} | {r['diff']:+.3f} |\n"
        )
    return {
        "06": ("".join(md6), {"title": t6, "setting": setting, "rows": rows6}),
        "07": ("".join(md7), {"title": t7, "setting": setting, "rows": rows7}),
    }
