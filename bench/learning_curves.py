"""Learning curves of a fit from its CSV log: validation F1 per group and allocator
over epochs and pairs seen, with the allocator parameters chosen on validation.

Run: ``python bench/learning_curves.py runs/demo/version_0 [--name demo]``
(a run folder of `lightning.pytorch.loggers.CSVLogger`, e.g. `make demo`'s);
writes `bench/results/learning_curves_<name>.json` and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402

GROUPS = ("self", "cross")  # the validation groups of the F2S task


def curves(run: Path, pairs_per_step: int) -> list[dict]:
    """One row per validation epoch of `run/metrics.csv`."""
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        if not r.get("val/f1"):
            continue
        step = int(r["step"]) + 1
        row = {
            "epoch": int(r["epoch"]),
            "steps": step,
            "steps x batch": step * pairs_per_step,
        }
        for g in GROUPS:
            for prefix, label in ((f"val/{g}", "MCF"), (f"val/mnn/{g}", "MNN")):
                v = r.get(f"{prefix}/f1")
                if v:
                    row[f"{g} F1 {label}"] = round(float(v), 3)
        for k in (
            "val/mcf/tau",
            "val/mcf/c_unmatched",
            "val/mcf/lam",
            "val/mnn/threshold",
        ):
            if r.get(k):
                row[k.removeprefix("val/")] = round(float(r[k]), 3)
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("run", type=Path, help="CSVLogger run folder (has metrics.csv)")
    p.add_argument("--name", default="demo")
    p.add_argument("--batch-size", type=int, default=32, help="pairs per step")
    a = p.parse_args(argv)
    rows = curves(a.run, a.batch_size)
    if not rows:
        raise SystemExit(f"{a.run / 'metrics.csv'}: no validation rows")
    save(
        f"learning_curves_{a.name}",
        rows,
        f"python bench/learning_curves.py {a.run} --name {a.name}",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
