"""Callbacks (the allocators of validation and test are the module's own config)."""

from __future__ import annotations

from lightning.pytorch.callbacks import Callback


class LossHistory(Callback):
    """Keep the training loss of every step (`.losses`), e.g. for overfit checks."""

    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:  # noqa: ANN001
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if loss is not None:
            self.losses.append(float(loss.detach()))
