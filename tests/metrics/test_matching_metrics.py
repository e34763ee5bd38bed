"""MatchingMetrics: hand-computed values, the conventions for empty samples and
denominators, m2o subset, DDP merge."""

from __future__ import annotations

import pytest
import torch

from sga.metrics import MatchingMetrics, many_to_one_mask, matching_metrics_per_sample

NONE = -1
# four samples padded to M = 5 (mask below), one more with no real node
GT = torch.tensor(
    [
        [0, 1, 2, NONE, NONE],  # A
        [NONE, NONE, NONE, NONE, NONE],  # B (3 real nodes)
        [4, 4, 1, NONE, NONE],  # C (3 real nodes)
        [2, 2, 2, 0, NONE],  # D (4 real nodes)
        [0, 0, 0, 0, 0],  # E (no real node)
    ]
)
PRED = torch.tensor(
    [
        [0, 2, NONE, NONE, 3],  # TP, FP (wrong), FN, TN, FP (spurious)
        [NONE, NONE, NONE, 5, 5],  # all TN (padding predictions ignored)
        [NONE, NONE, NONE, 1, 1],  # nothing predicted
        [2, 2, 1, 0, NONE],  # TP, TP, FP, TP
        [1, 1, 1, 1, 1],
    ]
)
MASK = torch.tensor(
    [
        [1, 1, 1, 1, 1],
        [1, 1, 1, 0, 0],
        [1, 1, 1, 0, 0],
        [1, 1, 1, 1, 0],
        [0, 0, 0, 0, 0],
    ],
    dtype=torch.bool,
)
NAN = float("nan")
# hand-computed per-sample values (A: TP 1, FP 2, FN 1, TN 1; D: TP 3, FP 1) under
# the default convention "skip": B (nothing to find, nothing predicted) has no
# P/R/F1/recall_strict, and accuracy 1
EXPECTED = {
    "accuracy": [2 / 5, 1.0, 0.0, 3 / 4, NAN],
    "precision": [1 / 3, NAN, 1.0, 3 / 4, NAN],
    "recall": [1 / 2, NAN, 0.0, 1.0, NAN],
    "f1": [0.4, NAN, 0.0, 6 / 7, NAN],
    "recall_strict": [1 / 3, NAN, 0.0, 3 / 4, NAN],
    # m2o subset: C nodes {0, 1} (share 4), D nodes {0, 1, 2} (share 2)
    "m2o_accuracy": [NAN, NAN, 0.0, 2 / 3, NAN],
    "m2o_precision": [NAN, NAN, 1.0, 2 / 3, NAN],
    "m2o_recall": [NAN, NAN, 0.0, 1.0, NAN],
    "m2o_f1": [NAN, NAN, 0.0, 0.8, NAN],
    "m2o_recall_strict": [NAN, NAN, 0.0, 2 / 3, NAN],
}


def _close(a: torch.Tensor, b: list[float]) -> None:
    torch.testing.assert_close(a, torch.tensor(b, dtype=torch.float64), equal_nan=True)


def test_per_sample_hand_computed() -> None:
    per = matching_metrics_per_sample(PRED, GT, MASK)
    for key, want in EXPECTED.items():
        _close(per[key], want)
    assert per["tp"].tolist() == [1, 0, 0, 3, 0]
    assert per["fp"].tolist() == [2, 0, 0, 1, 0]
    assert per["fn"].tolist() == [1, 0, 3, 0, 0]
    assert per["tn"].tolist() == [1, 3, 0, 0, 0]
    assert per["n_nodes"].tolist() == [5, 3, 3, 4, 0]
    assert per["n_m2o"].tolist() == [0, 0, 2, 3, 0]


@pytest.mark.parametrize("empty,b", [("skip", NAN), ("one", 1.0), ("zero", 0.0)])
def test_empty_sample_conventions(empty, b) -> None:
    """Only sample B (every node a TN) changes; its accuracy is 1 under each."""
    per = matching_metrics_per_sample(PRED, GT, MASK, empty=empty)
    for key in ("precision", "recall", "f1", "recall_strict"):
        want = list(EXPECTED[key])
        want[1] = b
        _close(per[key], want)
    _close(per["accuracy"], EXPECTED["accuracy"])
    metric = MatchingMetrics(empty=empty)
    metric.update(PRED, GT, MASK)
    out = metric.compute()
    scored = 3 if empty == "skip" else 4
    assert out["n_samples"] == 4 and out["n_scored"] == scored
    f1 = [0.4, 0.0, 6 / 7] + ([] if empty == "skip" else [b])
    torch.testing.assert_close(out["f1"], torch.tensor(f1).double().mean())
    torch.testing.assert_close(out["accuracy"], torch.tensor(2.15 / 4).double())
    with pytest.raises(ValueError, match="empty must be one of"):
        MatchingMetrics(empty="ignore")


def test_zero_division_zero() -> None:
    """zero_division fills the other empty denominators: C predicts nothing but
    has matches to find (P = 0/0)."""
    per = matching_metrics_per_sample(PRED, GT, MASK, zero_division=0.0)
    _close(per["precision"], [1 / 3, NAN, 0.0, 3 / 4, NAN])
    _close(per["recall"], [1 / 2, NAN, 0.0, 1.0, NAN])
    _close(per["f1"], [0.4, NAN, 0.0, 6 / 7, NAN])
    _close(per["accuracy"], EXPECTED["accuracy"])  # never an empty denominator
    spurious = matching_metrics_per_sample(  # nothing to find, one false claim
        torch.tensor([[NONE, 0]]), torch.tensor([[NONE, NONE]]), zero_division=0.0
    )
    _close(spurious["recall"], [0.0])
    _close(spurious["precision"], [0.0])


def test_class_averages_over_samples() -> None:
    metric = MatchingMetrics()
    metric.update(PRED, GT, MASK)
    out = metric.compute()
    for key, want in EXPECTED.items():
        vals = torch.tensor(want, dtype=torch.float64)
        torch.testing.assert_close(out[key], vals.nanmean())
    assert out["n_samples"] == 4 and out["m2o_n_samples"] == 2
    assert out["n_scored"] == 3
    assert (out["tp"], out["fp"], out["fn"], out["tn"]) == (4, 3, 4, 4)


def test_accuracy_equals_precision_when_every_node_is_matched() -> None:
    g = torch.Generator().manual_seed(0)
    gt = torch.randint(-1, 6, (32, 9), generator=g)
    pred = torch.randint(0, 6, (32, 9), generator=g)
    per = matching_metrics_per_sample(pred, gt)
    torch.testing.assert_close(per["accuracy"], per["precision"])


def test_many_to_one_mask_ignores_padding_and_unmatched() -> None:
    gt = torch.tensor([[3, 3, -1, -1, 3]])
    assert many_to_one_mask(gt).tolist() == [[True, True, False, False, True]]
    mask = torch.tensor([[1, 1, 1, 1, 0]], dtype=torch.bool)
    assert many_to_one_mask(gt, mask).tolist() == [[True, True, False, False, False]]
    assert many_to_one_mask(torch.tensor([[2, -1, 0]])).tolist() == [[False] * 3]


def test_ddp_merge_equals_single_pass() -> None:
    g = torch.Generator().manual_seed(1)
    gt = torch.randint(-1, 5, (40, 8), generator=g)
    pred = torch.where(
        torch.rand(40, 8, generator=g) < 0.6,
        gt,
        torch.randint(-1, 5, (40, 8), generator=g),
    )
    mask = torch.rand(40, 8, generator=g) < 0.9
    whole = MatchingMetrics()
    whole.update(pred, gt, mask)
    a, b = MatchingMetrics(), MatchingMetrics()
    a.update(pred[:13], gt[:13], mask[:13])
    b.update(pred[13:25], gt[13:25], mask[13:25])
    b.update(pred[25:], gt[25:], mask[25:])
    a.merge_state(b)  # what the "sum" reduction does across DDP ranks
    got, want = a.compute(), whole.compute()
    assert got.keys() == want.keys()
    for key in want:
        torch.testing.assert_close(got[key], want[key], equal_nan=True)
    for name, fx in whole._reductions.items():
        assert fx is not None and "sum" in getattr(fx, "__name__", str(fx)), name


def test_empty_metric_and_bad_shapes() -> None:
    with pytest.warns(UserWarning, match="was called before the ``update`` method"):
        out = MatchingMetrics().compute()  # torchmetrics says so; sga gives NaN
    assert torch.isnan(out["f1"]) and out["n_samples"] == 0
    with pytest.raises(ValueError):
        matching_metrics_per_sample(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError):
        matching_metrics_per_sample(
            torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(3, 2)
        )
