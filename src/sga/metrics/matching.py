"""Node-matching metrics of the paper. B: pairs, M: nodes of graph 0.

Per sample, over the real nodes of graph 0, with prediction p_i and ground truth g_i
(index into graph 1, -1 = no match):

* TP: p_i = g_i != -1; FP: p_i != -1 and p_i != g_i (a wrong match is a FP, not a
  FN); FN: g_i != -1 and p_i = -1; TN: p_i = g_i = -1.
* accuracy = (TP + TN) / N0, precision = TP / (TP + FP), recall = TP / (TP + FN),
  f1 = 2 P R / (P + R), recall_strict = TP / #(g_i != -1) (SuperGlue-style recall:
  wrong matches count as misses).

Then each metric is averaged over samples (paper Sec. 5.1). With every node matched
accuracy equals precision, as in the paper's tables.

A sample with nothing to find that predicts nothing (TP = FP = FN = 0, every real
node a TN) is scored by the convention ``empty`` (:data:`EMPTY`):

* ``"skip"`` (the default, :data:`DEFAULT_EMPTY`): it takes no part in the P, R, F1
  and recall_strict averages (NaN per sample) and counts in accuracy (1). This is
  the paper's reading: in the S2S analysis true negatives "are reflected in
  accuracy" but "do not contribute to the F1 score", and F1 falls at low overlap
  there, which a 1 for such samples would hide;
* ``"one"``: P = R = F1 = recall_strict = 1 (sklearn's ``zero_division=1``; sga's
  convention before it was named);
* ``"zero"``: P = R = F1 = recall_strict = 0.

Other empty denominators (``zero_division``, default 1): precision is 1 when a
sample predicts no match but has matches to find (P = 1, R = 0, F1 = 0), recall and
recall_strict are 1 when it has nothing to find but predicts matches (R = 1, P = 0,
F1 = 0); f1 is 0 when P + R = 0. Samples without real nodes are skipped (NaN per
sample, not counted in ``n_samples``). The means of P, R, F1 and recall_strict are
over the samples where they are defined (``n_scored``).

The many-to-one subset (``m2o_*``): nodes of graph 0 whose ground-truth target is
shared with another real node of graph 0 of the same sample; the same metrics over
that subset, averaged over the samples where it is not empty (``m2o_n_samples``).

:class:`~sga.metrics.accumulators.MatchingMetrics` accumulates them over batches
(torchmetrics, DDP); this module does not load torchmetrics.
"""

from __future__ import annotations

import torch

METRICS = ("accuracy", "precision", "recall", "f1", "recall_strict")
COUNTS = ("tp", "fp", "fn", "tn")
EMPTY = ("skip", "one", "zero")  # conventions for a sample with nothing to find
DEFAULT_EMPTY = "skip"
EMPTY_MEANING = {
    "skip": "left out of P/R/F1, counted in accuracy",
    "one": "P = R = F1 = 1",
    "zero": "P = R = F1 = 0",
}
_EMPTY_SCORED = ("precision", "recall", "f1", "recall_strict")


def check_empty(empty: str) -> str:
    """`empty` if it is one of :data:`EMPTY`, else ValueError."""
    if empty not in EMPTY:
        raise ValueError(f"empty must be one of {EMPTY}, got {empty!r}")
    return empty


def _ratio(num: torch.Tensor, den: torch.Tensor, empty: float) -> torch.Tensor:
    """num / den per sample, `empty` where den = 0."""
    return torch.where(den > 0, num / den.clamp(min=1), torch.full_like(num, empty))


def _scores(
    tp: torch.Tensor,
    fp: torch.Tensor,
    fn: torch.Tensor,
    tn: torch.Tensor,
    n_gt: torch.Tensor,
    zero_division: float,
    empty: str,
) -> dict[str, torch.Tensor]:
    """The five metrics `[B]` from per-sample counts (float64); NaN where no node
    (and, under ``empty="skip"``, P/R/F1/recall_strict of empty samples)."""
    n = tp + fp + fn + tn
    p = _ratio(tp, tp + fp, zero_division)
    r = _ratio(tp, tp + fn, zero_division)
    f1 = torch.where(p + r > 0, 2 * p * r / (p + r).clamp(min=1e-300), 0.0 * p)
    out = {
        "accuracy": _ratio(tp + tn, n, 0.0),
        "precision": p,
        "recall": r,
        "f1": f1,
        "recall_strict": _ratio(tp, n_gt, zero_division),
    }
    nan = torch.full_like(p, float("nan"))
    blank = (tp + fp + fn) == 0  # nothing to find, nothing predicted
    fill = {"skip": nan, "one": torch.ones_like(p), "zero": torch.zeros_like(p)}
    for k in _EMPTY_SCORED:
        out[k] = torch.where(blank, fill[empty], out[k])
    return {k: torch.where(n > 0, v, nan) for k, v in out.items()}


def many_to_one_mask(
    gt0: torch.Tensor, mask0: torch.Tensor | None = None
) -> torch.Tensor:
    """Nodes `[B, M]` whose gt target is shared with another real node of graph 0."""
    valid = torch.ones_like(gt0, dtype=torch.bool) if mask0 is None else mask0.bool()
    has = valid & (gt0 >= 0)
    m = gt0.shape[1]
    same = gt0[:, :, None] == gt0[:, None, :]  # [B, M, M]
    same &= has[:, :, None] & has[:, None, :]
    same &= ~torch.eye(m, dtype=torch.bool, device=gt0.device)
    return same.any(dim=2)


@torch.no_grad()
def matching_metrics_per_sample(
    pred0: torch.Tensor,
    gt0: torch.Tensor,
    mask0: torch.Tensor | None = None,
    zero_division: float = 1.0,
    empty: str = DEFAULT_EMPTY,
) -> dict[str, torch.Tensor]:
    """Per-sample matching metrics (see the module docstring).

    Args:
        pred0: predicted matches `[B, M]` long, -1 = none.
        gt0: ground-truth matches `[B, M]` long, -1 = none.
        mask0: `[B, M]` bool, True = real node; None = all real (padding must then
            be masked out by the caller: a padded -1/-1 would count as a TN).
        zero_division: value of a ratio with an empty denominator (samples with
            something to find or predicted).
        empty: convention for samples with nothing to find and nothing predicted
            (:data:`EMPTY`).

    Returns:
        dict of `[B]` tensors: ``accuracy``, ``precision``, ``recall``, ``f1``,
        ``recall_strict`` (float64, NaN for a sample without real nodes and where
        ``empty="skip"`` leaves a sample out), the same
        with prefix ``m2o_`` over the many-to-one subset (NaN where it is empty),
        counts ``tp``, ``fp``, ``fn``, ``tn``, ``n_nodes``, ``n_m2o`` (long).
    """
    if pred0.shape != gt0.shape or pred0.dim() != 2:
        raise ValueError(
            f"pred0 {tuple(pred0.shape)} and gt0 {tuple(gt0.shape)} must be [B, M]"
        )
    check_empty(empty)
    valid = torch.ones_like(gt0, dtype=torch.bool) if mask0 is None else mask0.bool()
    if valid.shape != gt0.shape:
        raise ValueError(f"mask0 {tuple(valid.shape)} must be {tuple(gt0.shape)}")
    pred0, gt0 = pred0.long(), gt0.long()
    flags = {
        "tp": (pred0 == gt0) & (gt0 >= 0),
        "fp": (pred0 >= 0) & (pred0 != gt0),
        "fn": (gt0 >= 0) & (pred0 < 0),
        "tn": (pred0 < 0) & (gt0 < 0),
    }
    m2o = many_to_one_mask(gt0, valid)
    out: dict[str, torch.Tensor] = {}
    for prefix, sel in (("", valid), ("m2o_", valid & m2o)):
        c = {k: (v & sel).sum(1).double() for k, v in flags.items()}
        n_gt = ((gt0 >= 0) & sel).sum(1).double()
        for k, v in _scores(
            c["tp"], c["fp"], c["fn"], c["tn"], n_gt, zero_division, empty
        ).items():
            out[prefix + k] = v
        if not prefix:
            out.update({k: v.long() for k, v in c.items()})
    out["n_nodes"] = valid.sum(1)
    out["n_m2o"] = (valid & m2o).sum(1)
    return out
