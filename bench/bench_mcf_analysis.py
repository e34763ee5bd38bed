"""Where MCF wins or loses against MNN, for one checkpoint: the score scale the
trained matcher produces against the allocators' parameters, and each term of
MCF's cost (the candidate threshold tau, C_unm, the geometric penalty lambda)
switched off or set to the paper's value in turn.

Analysis only: the numbers are on the test groups, but nothing here chooses a
parameter (the checkpoint's own were chosen on validation during training).

The many-to-one rows: how the frame nodes that share their map node with
another frame node are allocated by MCF (right, unmatched, wrong), and their
true pair's score. LightGlue's double softmax normalises each column over the
frame nodes too, so two frame nodes of one map node share its mass. The last
variant feeds MCF the row softmax instead (each frame node's distribution over
the map nodes, times both matchabilities), with MCF's parameters for it
chosen on validation by the same search as the checkpoint's, with as many
trials (its F1 there is reported beside the checkpoint's).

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
from sga.allocators.tuning import TUNE_TRIALS, allocate_cached, tune  # noqa: E402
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


def row_scores(out: dict, dense: dict) -> torch.Tensor:
    """`[B, M+1, N+1]` the matcher's assignment with the row softmax of `sim` in
    place of the double softmax: `softmax_j(s_ij) sig(z0_i) sig(z1_j)`."""
    m0, m1 = dense["mask0"], dense["mask1"]
    la = out["log_assignment"].clone()
    rows = out["sim"].masked_fill(~m1[:, None], float("-inf")).log_softmax(2)
    z0 = out["matchability0"].clamp(min=1e-12).log()
    z1 = out["matchability1"].clamp(min=1e-12).log()
    inner = rows + z0[:, :, None] + z1[:, None, :]
    la[:, :-1, :-1] = inner.masked_fill(~(m0[:, :, None] & m1[:, None]), -torch.inf)
    return la.exp()


def many_to_one(preds: list, cached: list) -> dict:
    """MCF's answer on the frame nodes whose map node another frame node of
    the sample shares, and the median score of their true pair."""
    got = {"right": 0, "unmatched": 0, "wrong": 0}
    true = []
    for (pred, d), (s, _) in zip(preds, cached, strict=True):
        gt = d["matches0"].masked_fill(~d["mask0"], -1)
        shared = (gt[:, :, None] == gt[:, None, :]).sum(-1) >= 2
        for b, i in (shared & (gt >= 0)).nonzero().tolist():
            j, p = int(gt[b, i]), int(pred[b, i])
            got["right" if p == j else "unmatched" if p < 0 else "wrong"] += 1
            true.append(float(s[b, i, j]))
    n = max(sum(got.values()), 1)
    return {
        **{f"many-to-one {k}": round(v / n, 3) for k, v in got.items()},
        "many-to-one true P p50": round(float(np.median(true)), 4) if true else None,
    }


def encoded(aligner: Aligner, edges, loaders) -> tuple[list, list]:  # noqa: ANN001
    """`(scores, dense)` batches of the loaders, with the double softmax and
    with :func:`row_scores`."""
    both, rows = [], []
    with torch.no_grad():
        for loader in loaders:
            for batch in loader:
                out, dense = aligner.model(edges(batch))
                both.append((out["log_assignment"].exp(), dense))
                rows.append((row_scores(out, dense), dense))
    return both, rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--ckpt", required=True)
    p.add_argument("--max-pairs", type=int, default=None)
    a = p.parse_args(argv)
    aligner = Aligner.load(a.ckpt)
    dm = ScanNetSGDataModule(max_eval_pairs=a.max_pairs)
    dm.prepare_data()
    dm.setup("fit")
    dm.setup("test")
    edges = own_edges(aligner, (dm.k, dm.max_dist))
    own = aligner.allocators
    mcf = own["mcf"]
    # the row softmax's MCF parameters, chosen on validation as the fit chose
    # the checkpoint's (and the checkpoint's searched on from its own values)
    val, val_rows = encoded(aligner, edges, dm.val_dataloader())
    # as many trials as the fit's three epochs of searching gave the checkpoint
    mcf_rows, f1_rows = tune("mcf", val_rows, 3 * TUNE_TRIALS)
    f1_own = tune("mcf", val, start=mcf)[1]
    rows = [
        {
            "group": "validation",
            "variant": "MCF F1: double softmax (checkpoint's, searched on) / rows",
            "f1": f"{f1_own:.4f} / {f1_rows:.4f}",
            "row softmax's MCF parameters": {
                k: round(v, 4) for k, v in mcf_rows.items()
            },
        }
    ]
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
    for group, loader in zip(dm.group_names("test"), dm.test_dataloader(), strict=True):
        cached, cached_rows = encoded(aligner, edges, [loader])
        rows.append({"group": group, "variant": "score scale", **scale(cached)})
        for label, (name, params) in variants.items():
            preds = allocate_cached(name, cached, params)
            rows.append({"group": group, "variant": label, **metrics(preds)})
            if label == "MCF (checkpoint's)":
                rows[-1].update(many_to_one(preds, cached))
        preds = allocate_cached("mcf", cached_rows, mcf_rows)
        rows.append(
            {
                "group": group,
                "variant": "MCF on the row softmax (parameters chosen on validation)",
                **metrics(preds),
                **many_to_one(preds, cached_rows),
            }
        )
        print(f"analysed {group}", flush=True)
    save("mcf_analysis", rows, f"python bench/bench_mcf_analysis.py --ckpt {a.ckpt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
