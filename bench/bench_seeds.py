"""The `make demo` recipe on several seeds: F1 per group and method, mean and 95 %
Student-t interval over seeds, and the margin of Ours (demo H DGSA + MCF) over the
best zero-shot baseline of each group.

Each seed trains `configs/demo.yaml` with `--seed_everything=<seed>` (the
allocator parameters chosen on validation are part of the checkpoint) and
evaluates its best checkpoint as `make demo` does: baselines' thresholds tuned on
validation, the model's allocators its checkpoint's own (`paper`); with
``--protocol tuned`` also re-tuned on validation like the baselines (the test set
is never used for a choice). The margin is computed per seed (the best baseline
of a group is the one with the highest mean F1 over the seeds) and its interval
is over seeds. The fits and evaluations are jobs of :mod:`sga.pipelines.jobs` on
submitit, cached in `--runs` by their command's hash (a rerun does only what is
missing; a failed job is retried once, then reported).

``--task all`` trains the recipe on the F2S and S2S training pairs together
(``--data.task=all``; results in ``seeds_task_all``).

Run: ``python bench/bench_seeds.py [--seeds 0 1 2] [--protocol paper tuned]
[--task f2s|all] [--runs runs/bench_seeds] [--workers 1] [--launcher local|slurm]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.metrics.intervals import format_interval as t_interval  # noqa: E402
from sga.metrics.intervals import t_interval as interval  # noqa: E402
from sga.pipelines.jobs import launch  # noqa: E402
from sga.pipelines.matching_eval import BASELINES  # noqa: E402
from sga.pipelines.plans.common import (  # noqa: E402
    SCALES,
    eval_job,
    fit_job,
    read_results,
)

OURS = "MCF"  # the paper's Final allocator


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument(
        "--protocol", nargs="+", default=["paper"], choices=["paper", "tuned"]
    )
    p.add_argument(
        "--task",
        default="f2s",
        choices=["f2s", "all"],
        help="the demo's training pairs: F2S (make demo), or F2S and S2S together",
    )
    p.add_argument("--runs", default="runs/bench_seeds")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--launcher", default="local", choices=["local", "slurm", "debug"])
    a = p.parse_args(argv)
    scale = SCALES["demo"]
    jobs = []
    tag = "" if a.task == "f2s" else f"_{a.task}"  # the make demo recipe: none
    for seed in a.seeds:
        fit = f"fit_demo_s{seed}{tag}"
        jobs.append(fit_job(fit, ("demo.yaml",), seed, scale, task=a.task))
        for protocol in a.protocol:
            jobs.append(
                eval_job(
                    f"eval_demo_s{seed}{tag}_{protocol}",
                    fit,
                    scale,
                    baselines=True,
                    protocol=protocol,
                )
            )
    outcomes = {o.name: o for o in launch(jobs, Path(a.runs), a.launcher, a.workers)}
    bad = [o for o in outcomes.values() if o.status in ("failed", "blocked")]
    if bad:
        for o in bad:
            print(f"{o.status}: {o.name}: {o.error}", file=sys.stderr)
        return 1
    rows, summary = [], {}
    baselines = set(BASELINES.values())
    for protocol in a.protocol:
        f1: dict[tuple[str, str], list[float]] = {}  # (method, group) -> per seed
        m2o: dict[tuple[str, str], list[float]] = {}
        for seed in a.seeds:
            res = read_results(outcomes[f"eval_demo_s{seed}{tag}_{protocol}"])
            for group, methods in res.items():
                for name, metrics in methods.items():
                    label = name
                    for alloc in ("MNN", "MCF"):
                        if name.endswith(f"+ {alloc}"):
                            label = f"Ours demo H DGSA + {alloc}"
                    f1.setdefault((label, group), []).append(metrics["f1"])
                    if np.isfinite(metrics.get("m2o_recall", np.nan)):
                        m2o.setdefault((label, group), []).append(metrics["m2o_recall"])
        groups = sorted({g for _, g in f1})
        methods = sorted({m for m, _ in f1}, key=lambda m: (m.startswith("Ours"), m))
        for m in methods:
            row = {"protocol": protocol, "method": m}
            row.update({g: t_interval(f1[m, g]) for g in groups})
            rows.append(row)
        margin_row = {
            "protocol": protocol,
            "method": "margin: Ours + MCF - best zero-shot",
        }
        best_row = {"protocol": protocol, "method": "best zero-shot baseline"}
        for g in groups:
            zs = [m for m in methods if m in baselines]
            best = max(zs, key=lambda m: np.mean(f1[m, g]))
            diff = np.subtract(f1[f"Ours demo H DGSA + {OURS}", g], f1[best, g])
            margin_row[g] = t_interval(diff.tolist())
            best_row[g] = best
            mean, lo, hi = interval(diff.tolist())
            summary[f"{protocol}/{g}"] = {
                "best_baseline": best,
                "margin_mean": mean,
                "margin_lo": lo,
                "margin_hi": hi,
            }
        rows += [best_row, margin_row]
        for alloc in ("MNN", "MCF"):
            key = f"Ours demo H DGSA + {alloc}"
            if any((key, g) in m2o for g in groups):
                row = {"protocol": protocol, "method": f"{key}: many-to-one recall"}
                row.update(
                    {g: t_interval(m2o[key, g]) for g in groups if (key, g) in m2o}
                )
                rows.append(row)
    for k, v in summary.items():
        ok = v["margin_mean"] >= 0.05 and v["margin_lo"] > 0
        print(
            f"{k}: margin over {v['best_baseline']} {v['margin_mean']:+.3f} "
            f"[{v['margin_lo']:+.3f}, {v['margin_hi']:+.3f}] "
            f"({'meets' if ok else 'misses'} >= 0.05 with the interval above 0)"
        )
    seeds = " ".join(map(str, a.seeds))
    protocols = " ".join(a.protocol)
    task = "" if a.task == "f2s" else f" --task {a.task}"
    save(
        "seeds" + tag.replace("_", "_task_"),
        rows,
        f"python bench/bench_seeds.py --seeds {seeds} --protocol {protocols}{task}",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
