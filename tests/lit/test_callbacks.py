"""AllocatorCallback: runs the configured allocators on validation/test outputs
and feeds their metrics to the module, per stage, group and allocator."""

from __future__ import annotations

import pytest
import torch

from sga.allocators import mcf, mnn
from sga.lit.callbacks import AllocatorCallback
from sga.metrics import MatchingMetrics


class _Module:
    """Stands in for AlignmentModule: metric(stage, group, allocator)."""

    def __init__(self) -> None:
        self.metrics: dict[tuple[str, str, str], MatchingMetrics] = {}

    def metric(self, stage: str, group: str, allocator: str) -> MatchingMetrics:
        return self.metrics.setdefault((stage, group, allocator), MatchingMetrics())


def _outputs(group: str = "cross") -> dict:
    g = torch.Generator().manual_seed(0)
    s = torch.rand(2, 5, 6, generator=g) ** 4
    s = s / s.sum(2, keepdim=True)
    return {
        "scores": s,
        "pos0": torch.rand(2, 4, 3, generator=g),
        "pos1": torch.rand(2, 5, 3, generator=g),
        "mask0": torch.ones(2, 4, dtype=torch.bool),
        "mask1": torch.ones(2, 5, dtype=torch.bool),
        "matches0": torch.tensor([[0, 1, -1, 2], [3, -1, 4, 0]]),
        "group": group,
    }


def test_each_allocator_updates_its_own_metric_with_its_own_matches():
    cb = AllocatorCallback(["mcf", "mnn"], params={"mnn": {"threshold": 0.05}})
    mod, out = _Module(), _outputs()
    cb.on_validation_batch_end(None, mod, out, None, 0)
    assert set(mod.metrics) == {("val", "cross", "mcf"), ("val", "cross", "mnn")}
    for name, pred in (
        ("mcf", mcf(out["scores"], out["pos0"], out["pos1"])),
        ("mnn", mnn(out["scores"], 0.05)),
    ):
        ref = MatchingMetrics()
        ref.update(pred, out["matches0"], out["mask0"])
        got = mod.metrics[("val", "cross", name)].compute()
        want = ref.compute()
        for k in want:  # NaN where a subset is empty (many-to-one)
            torch.testing.assert_close(got[k], want[k], equal_nan=True, rtol=0, atol=0)


def test_stages_filter_and_unknown_allocators_fail():
    cb = AllocatorCallback(["mcf"], stages=["test"])
    mod = _Module()
    cb.on_validation_batch_end(None, mod, _outputs(), None, 0)
    assert not mod.metrics
    cb.on_test_batch_end(None, mod, _outputs("self"), None, 0)
    assert set(mod.metrics) == {("test", "self", "mcf")}
    cb.on_test_batch_end(None, mod, None, None, 0)  # no outputs: nothing to do
    with pytest.raises(ValueError, match="unknown allocator"):
        AllocatorCallback(["greedy"])
