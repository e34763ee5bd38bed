"""Callbacks: extra allocators on validation/test outputs, logged per allocator."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback

from sga.allocators import ALLOCATORS, allocate


def run_allocator(name: str, out: dict[str, Any], **params: Any) -> torch.Tensor:
    """Apply allocator `name` ("mnn" or "mcf") to a validation step's outputs."""
    return allocate(
        name,
        out["scores"],
        out["pos0"],
        out["pos1"],
        out["mask0"],
        out["mask1"],
        **params,
    )


class AllocatorCallback(Callback):
    """Run more allocators on the validation/test outputs of an AlignmentModule.

    Metrics are logged as `val/<allocator>/<group>/<metric>` (e.g.
    `val/mcf/cross/f1`) and `val/<allocator>/f1` (mean over groups); the module's
    own MNN metrics stay at `val/<group>/...`.

    Args:
        allocators: names of the allocators to run ("mcf", "mnn").
        params: keyword arguments per allocator, e.g. `{"mcf": {"tau": 0.3}}`.
        stages: where to run ("val", "test").
    """

    def __init__(
        self,
        allocators: list[str] | None = None,
        params: dict[str, dict[str, Any]] | None = None,
        stages: list[str] | None = None,
    ) -> None:
        self.allocators = list(allocators or ["mcf"])
        self.params = dict(params or {})
        self.stages = list(stages or ["val", "test"])
        for a in self.allocators:
            if a not in ALLOCATORS:
                raise ValueError(f"unknown allocator {a!r} (use 'mnn' or 'mcf')")

    def _batch_end(
        self, stage: str, pl_module: L.LightningModule, outputs: Any
    ) -> None:
        if stage not in self.stages or not isinstance(outputs, dict):
            return
        for name in self.allocators:
            pred = run_allocator(name, outputs, **self.params.get(name, {}))
            metric = pl_module.metric(stage, outputs["group"], allocator=name)
            metric.update(pred, outputs["matches0"], outputs["mask0"])

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ) -> None:  # noqa: ANN001
        self._batch_end("val", pl_module, outputs)

    def on_test_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ) -> None:  # noqa: ANN001
        self._batch_end("test", pl_module, outputs)


class LossHistory(Callback):
    """Keep the training loss of every step (`.losses`), e.g. for overfit checks."""

    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:  # noqa: ANN001
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if loss is not None:
            self.losses.append(float(loss.detach()))
