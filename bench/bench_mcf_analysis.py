"""Where MCF wins or loses against MNN, for one checkpoint: the score scale the
trained matcher produces against the allocators' parameters, and each term of
MCF's cost (the candidate threshold tau, C_unm, the geometric penalty lambda)
switched off or set to the paper's value in turn.

Analysis only: the numbers are on the test groups, but nothing here chooses a
parameter (the checkpoint's own were chosen on validation during training).

Run: ``python bench/bench_mcf_analysis.py --ckpt CKPT [--max-pairs N]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.allocators.dispatch import DEFAULT_PARAMS  # noqa: E402
from sga.allocators.tuning import allocate_cached  # noqa: E402
from sga.data.datamodule import ScanNetSGDataModule  # noqa: E402
from sga.metrics import MatchingMetrics  # noqa: E402
from sga.pipelines.aligner import Aligner  # noqa: E402
from sga.pipelines.matching_eval import own_edges  # noqa: E402


def metrics(preds: list) -> dict:
    """P / R / F1 and many-to-one recall of `(matches0, dense)` pairs."""
    m = MatchingMetrics()
    for pred, d in preds:
        m.update(pred, d["matches0"], d["mask0"])
    v = m.compute()
    return {
        k: round(float(v[k]), 3) for k in ("precision", "recall", "f1", "m2o_recall")
    }


def scale(cached: list) -> dict:
    """Quantiles of the true pairs' scores P[i, m(i)] and of the best wrong score
    of each row, as probabilities and as -log P."""
    true, wrong = [], []
    for s, d in cached:
        p = s[:, :-1, :-1]
        gt, ok = d["matches0"], (d["matches0"] >= 0) & d["mask0"]
        valid = d["mask0"][:, :, None] & d["mask1"][:, None, :]
        pt = torch.gather(p, 2, gt.clamp(min=0).unsqueeze(-1)).squeeze(-1)
        true.append(pt[ok])
        other = p.masked_fill(~valid, 0.0).scatter(
            2, gt.clamp(min=0).unsqueeze(-1), 0.0
        )
        wrong.append(other.amax(-1)[d["mask0"]])
    t, w = torch.cat(true).double().numpy(), torch.cat(wrong).double().numpy()
    q = lambda a, x: round(float(np.quantile(a, x)), 4)  # noqa: E731
    return {
        "true P p10 / p50": f"{q(t, 0.1)} / {q(t, 0.5)}",
        "true -log P p50 / p90": (
            f"{-np.log(q(t, 0.5)):.2f} / {-np.log(max(q(t, 0.1), 1e-12)):.2f}"
        ),
        "best wrong P p50 / p90": f"{q(w, 0.5)} / {q(w, 0.9)}",
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--ckpt", required=True)
    p.add_argument("--max-pairs", type=int, default=None)
    a = p.parse_args(argv)
    aligner = Aligner.load(a.ckpt)
    dm = ScanNetSGDataModule(max_eval_pairs=a.max_pairs)
    dm.prepare_data()
    dm.setup("test")
    edges = own_edges(aligner, (dm.k, dm.max_dist))
    own = aligner.allocators
    mcf = own["mcf"]
    variants = {
        "MNN (checkpoint's)": ("mnn", own["mnn"]),
        "MNN (paper: 0.2)": ("mnn", DEFAULT_PARAMS["mnn"]),
        "MCF (checkpoint's)": ("mcf", mcf),
        "MCF, no penalty (lambda 0)": ("mcf", {**mcf, "lam": 0.0}),
        "MCF, paper lambda 1": ("mcf", {**mcf, "lam": 1.0}),
        "MCF, paper tau 0.3": ("mcf", {**mcf, "tau": 0.3}),
        "MCF, paper C_unm 2": ("mcf", {**mcf, "c_unmatched": 2.0}),
        "MCF (paper: all three)": ("mcf", DEFAULT_PARAMS["mcf"]),
    }
    rows = []
    for group, loader in zip(dm.group_names("test"), dm.test_dataloader(), strict=True):
        cached = []
        with torch.no_grad():
            for batch in loader:
                out, dense = aligner.model(edges(batch))
                cached.append((out["log_assignment"].exp(), dense))
        rows.append({"group": group, "variant": "score scale", **scale(cached)})
        for label, (name, params) in variants.items():
            res = metrics(allocate_cached(name, cached, params))
            rows.append({"group": group, "variant": label, **res})
        print(f"analysed {group}", flush=True)
    save("mcf_analysis", rows, f"python bench/bench_mcf_analysis.py --ckpt {a.ckpt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
