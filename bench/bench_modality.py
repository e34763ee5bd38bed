"""One checkpoint for graphs with and without visual features (modality dropout).

Trains `configs/demo.yaml` (the `make demo` model: modality dropout on) and the
same config with dropout off, for each seed, then evaluates every checkpoint
with `sga.pipelines.evaluation.run_evaluation` on the synthetic test groups
twice: with VL features removed from both graphs (against Bert CosSim, the
text-only zero-shot baseline) and with every feature (against the plain demo).
Baseline thresholds are tuned on validation under the same condition and the
models keep their allocator values (the `paper` protocol), as `make demo` does
(seed 0 with VL is `make demo`'s run and evaluation). Reported: F1 per group and
model (mean over seeds), and the F1 loss of dropout with VL present, with a 95 %
t-interval over seeds. Run: ``python bench/bench_modality.py [--seeds 0 1 2]
[--runs DIR]`` (about 45 min per seed on this 2-core Xeon; finished runs and
evaluations in --runs are reused).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.fit import main as fit  # noqa: E402
from sga.pipelines.evaluation import run_evaluation  # noqa: E402

PLAIN = [
    "--model.init_args.modality_dropout=null",
    "--model.init_args.encoder.init_args.learn_missing=false",
]
T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}  # t quantiles by dof


def checkpoint(runs: Path, variant: str, seed: int) -> Path:
    """Train (or reuse) one demo variant; its best checkpoint."""
    root = runs / f"{variant}_s{seed}"
    done = root / "done.json"
    if done.exists():
        return Path(json.loads(done.read_text())["ckpt"])
    cli = fit(
        [
            "fit",
            "--config",
            "demo.yaml",
            f"--seed_everything={seed}",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            f"--trainer.default_root_dir={root}",
            *(PLAIN if variant == "plain" else []),
        ]
    )
    cb = cli.trainer.checkpoint_callback
    ckpt = cb.best_model_path or cb.last_model_path
    done.write_text(json.dumps({"ckpt": ckpt}))
    return Path(ckpt)


def evaluate(runs: Path, ckpt: Path, tag: str, without: tuple[str, ...]) -> dict:
    """`{group: {method: metrics}}` of one checkpoint (reused when present)."""
    out = runs / "eval" / tag
    if (out / "results.json").exists():
        return json.loads((out / "results.json").read_text())["results"]
    summary, _ = run_evaluation(  # what make demo runs (all baselines, MNN, MCF)
        [str(ckpt)],
        out=out,
        without=without,
        command=f"bench/bench_modality.py ({tag})",
    )
    return summary


def model_f1(results: dict, group: str) -> float:
    """F1 of the one checkpoint's MCF row of a group."""
    (name,) = [k for k in results[group] if k.endswith("+ MCF")]
    return results[group][name]["f1"]


def t_interval(x: list[float]) -> str:
    """`mean [lo, hi]` 95 % t-interval over seeds."""
    a = np.asarray(x, dtype=np.float64)
    if len(a) < 2:
        return f"{a.mean():.3f}"
    half = T_975.get(len(a) - 1, 1.96) * a.std(ddof=1) / math.sqrt(len(a))
    return f"{a.mean():.3f} [{a.mean() - half:.3f}, {a.mean() + half:.3f}]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs", default="runs/bench_modality", help="work folder")
    a = p.parse_args(argv)
    runs = Path(a.runs)
    f1: dict[tuple[str, str, str], list[float]] = {}  # (condition, method, group)
    for seed in a.seeds:
        for variant in ("dropout", "plain"):
            ckpt = checkpoint(runs, variant, seed)
            conditions = {"with VL": ()}
            if variant == "dropout":
                conditions["without VL"] = ("vl",)
            for cond, without in conditions.items():
                tag = f"{variant}_s{seed}_{'novl' if without else 'all'}"
                res = evaluate(runs, ckpt, tag, without)
                base = "Bert CosSim" if without else "VLM+Bert CosSim"
                for group in res:
                    key = "demo (dropout)" if variant == "dropout" else "demo (plain)"
                    f1.setdefault((cond, key, group), []).append(model_f1(res, group))
                    if variant == "dropout":  # the baselines once per seed
                        f1.setdefault((cond, base, group), []).append(
                            res[group][base]["f1"]
                        )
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
    save(
        "modality_dropout",
        rows,
        "python bench/bench_modality.py --seeds " + " ".join(map(str, a.seeds)),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
