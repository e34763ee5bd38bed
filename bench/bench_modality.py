"""One checkpoint for graphs with and without visual features (modality dropout).

Trains `configs/demo.yaml` (the `make demo` model: modality dropout on) and the
same config with dropout off, for each seed, then evaluates every checkpoint
with `sga.pipelines.matching_eval.run_evaluation` on the synthetic test groups
twice: with VL features removed from both graphs (against Bert CosSim, the
text-only zero-shot baseline) and with every feature (against the plain demo).
Baseline thresholds are tuned on validation under the same condition and the
models keep their allocator values (the `paper` protocol), as `make demo` does
(seed 0 with VL is `make demo`'s run and evaluation). Reported: F1 per group and
model (mean over seeds), and the F1 loss of dropout with VL present, with a 95 %
t-interval over seeds. Run: ``python bench/bench_modality.py [--seeds 0 1 2]
[--dustbins matchability|complement] [--runs DIR] [--workers 2]`` (about 45 min
per seed on this 2-core Xeon in one process; `--workers 2` runs the fits and
evaluations as two one-thread jobs at a time, about 1.2x sooner). The fits and
evaluations are jobs of :mod:`sga.pipelines.jobs` on submitit, cached in --runs
by their command's hash; a failed job is retried once, then reported.
``--dustbins`` picks LightGlue3D's dustbins for both variants: the demo's
``matchability`` (runs in `runs/bench_modality_matchability`) or the previous
release's ``complement`` (runs in `runs/bench_modality`, where its first seed
was trained before the demo changed).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_variants import variant_jobs  # noqa: E402
from common import save  # noqa: E402
from sga.metrics.intervals import format_interval as t_interval  # noqa: E402
from sga.pipelines.jobs import Resources, launch  # noqa: E402
from sga.pipelines.plans.common import model_metrics, read_results  # noqa: E402

PLAIN = [
    "--model.init_args.modality_dropout=null",
    "--model.init_args.encoder.init_args.learn_missing=false",
]
# runs folder and result name per dustbins form (complement: the earlier release's)
RUNS = {
    "complement": "runs/bench_modality",
    "matchability": "runs/bench_modality_matchability",
}
RESULT = {
    "complement": "modality_dropout",
    "matchability": "modality_dropout_matchability",
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--dustbins", choices=sorted(RUNS), default="matchability")
    p.add_argument("--runs", help="work folder (default: by --dustbins)")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes of one thread each for the fits and evaluations",
    )
    a = p.parse_args(argv)
    runs = Path(a.runs or RUNS[a.dustbins])
    form = [f"--model.init_args.matcher.init_args.dustbins={a.dustbins}"]
    threads = 1 if a.workers > 1 else Resources().cpus
    jobs, evals = [], {}
    for seed in a.seeds:
        for variant in ("dropout", "plain"):
            over = [*form, *(PLAIN if variant == "plain" else [])]
            fit, ev = variant_jobs("demo.yaml", variant, over, seed, threads)
            jobs += [fit, dataclasses.replace(ev, name=f"eval_{variant}_s{seed}_all")]
            evals[variant, seed, "with VL"] = f"eval_{variant}_s{seed}_all"
            if variant == "dropout":  # the same evaluation without VL features
                novl = dataclasses.replace(
                    ev,
                    name=f"eval_{variant}_s{seed}_novl",
                    argv=(*ev.argv, "--without", "vl"),
                )
                jobs.append(novl)
                evals[variant, seed, "without VL"] = novl.name
    outcomes = {o.name: o for o in launch(jobs, runs, "local", a.workers)}
    bad = [o for o in outcomes.values() if o.status in ("failed", "blocked")]
    if bad:
        for o in bad:
            print(f"{o.status}: {o.name}: {o.error}", file=sys.stderr)
        return 1
    f1: dict[tuple[str, str, str], list[float]] = {}  # (condition, method, group)
    for (variant, _, cond), name in evals.items():
        res = read_results(outcomes[name])
        base = "Bert CosSim" if cond == "without VL" else "VLM+Bert CosSim"
        for group in res:
            key = "demo (dropout)" if variant == "dropout" else "demo (plain)"
            f1.setdefault((cond, key, group), []).append(
                model_metrics(res, group, "MCF")["f1"]
            )
            if variant == "dropout":  # the baselines once per seed
                f1.setdefault((cond, base, group), []).append(res[group][base]["f1"])
    groups = sorted({g for _, _, g in f1})
    rows = []
    for cond in ("without VL", "with VL"):
        methods = sorted({m for c, m, _ in f1 if c == cond})
        for m in methods:
            row = {"features": cond, "method": m}
            for g in groups:
                row[g] = t_interval(f1[cond, m, g])
            row["mean"] = t_interval(
                np.mean([f1[cond, m, g] for g in groups], axis=0).tolist()
            )
            rows.append(row)
    # the cost of dropout with VL present: plain - dropout, per group and mean
    diff = {
        g: np.subtract(
            f1["with VL", "demo (plain)", g], f1["with VL", "demo (dropout)", g]
        )
        for g in groups
    }
    loss = np.mean([diff[g] for g in groups], axis=0)
    rows.append(
        {
            "features": "with VL",
            "method": "F1 loss of dropout (plain - dropout)",
            **{g: t_interval(diff[g].tolist()) for g in groups},
            "mean": t_interval(loss.tolist()),
        }
    )
    beats = all(
        np.mean(f1["without VL", "demo (dropout)", g])
        > np.mean(f1["without VL", "Bert CosSim", g])
        for g in groups
    )
    print(f"without VL the dropout demo beats Bert CosSim on every group: {beats}")
    print(f"F1 loss with VL present (plain - dropout): {t_interval(loss.tolist())}")
    seeds = " ".join(map(str, a.seeds))
    save(
        RESULT[a.dustbins],
        rows,
        f"python bench/bench_modality.py --dustbins {a.dustbins} --seeds {seeds}",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
