"""Scene retrieval as a LightningModule. B: pairs, D: CLS width, Q/T: queries/db."""

from __future__ import annotations

import warnings
from typing import Any, Literal

import lightning as L
import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor, nn
from torch_geometric.data import Batch

from sga.checkpoint import stamp
from sga.data.pair import pair_count
from sga.data.scene_ids import database_rows, scene_ids
from sga.lit._checkpoint import CheckedLoad, data_config, load_rng, save_rng
from sga.lit.alignment import _adamw, _is_plain, load_prefixed_state
from sga.losses.triplet import TripletLoss
from sga.metrics.retrieval import recall_at_k
from sga.models.retrieval_model import SceneRetrievalModel


class RetrievalModule(CheckedLoad, L.LightningModule):
    """CLS scene embedding trained with a hardest-negative triplet loss on F2S pairs.

    Anchor: CLS of the frame graph (graph 0); positive: CLS of its scan graph
    (graph 1); negative: the closest positive of another pair of the batch from
    a different scene (pairs of one scene share its scan graph and are never
    negatives of each other; what "scene" means is `level`). Validation:
    Recall@K of the frame queries against a database with one scan graph per
    scene (see :func:`sga.data.scene_ids.database_rows`) built from the whole
    validation split, logged as `val/recall@1`, ..., and the triplet loss as
    `val/loss` (DDP: gathered over ranks before the recall is computed).

    Args:
        encoder: node encoder (FFN, T-GNN, DGSA).
        embedding: :class:`sga.models.SceneEmbedding` over the encoder's output.
        loss: :class:`sga.losses.TripletLoss` (default: margin 0.5).
        optimizer: optimizer factory (default AdamW, lr 2e-4).
        scheduler: optional LR scheduler factory.
        init_from: path of a trained AlignmentModule checkpoint whose encoder
            weights (`model.encoder.*`) start this encoder (read with
            weights_only=True); a RetrievalModule checkpoint works too.
        freeze_encoder: train the embedding only (the encoder stays in eval mode).
        level: "room" (default): the scans of a room (scene0000_00,
            scene0000_01, ...) are one scene: never negatives of each other, and
            the validation database holds one graph per room (its `_00` scan).
            "scan": only pairs with equal `scene1` are exempt and the database
            holds every scan graph. ScanNet-SG pairs every frame with each scan
            of its room (self and cross groups), so at the scan level the same
            frame is a positive of one scan and a negative of another: the loss
            cannot fall far below the margin there.
        ks: the K of the logged Recall@K.
    """

    def __init__(
        self,
        encoder: nn.Module,
        embedding: nn.Module,
        loss: nn.Module | None = None,
        optimizer: OptimizerCallable = _adamw,
        scheduler: LRSchedulerCallable | None = None,
        init_from: str | None = None,
        freeze_encoder: bool = False,
        level: Literal["scan", "room"] = "room",
        ks: list[int] | None = None,
    ) -> None:
        super().__init__()
        # plain hparams only (see AlignmentModule): checkpoints load weights_only
        with warnings.catch_warnings():
            # modules passed as objects (not under LightningCLI) are dropped
            # from the hyper-parameters just below: Lightning's advice to
            # ignore them is what the next lines do
            warnings.filterwarnings(
                "ignore", message="Attribute '.*' is an instance of `nn.Module`"
            )
            self.save_hyperparameters(logger=False)
        for key in [k for k, v in self.hparams.items() if not _is_plain(v)]:
            del self.hparams[key]
        if level not in ("scan", "room"):
            raise ValueError(f"level must be 'scan' or 'room', got {level!r}")
        out_dim = getattr(encoder, "out_dim", None)
        proj, cls = (
            getattr(embedding, "input_proj", None),
            getattr(embedding, "cls", None),
        )
        in_dim = (
            proj.in_features
            if isinstance(proj, nn.Linear)
            else (cls.shape[-1] if isinstance(cls, Tensor) else None)
        )
        if out_dim is not None and in_dim is not None and out_dim != in_dim:
            raise ValueError(
                f"the encoder gives {out_dim}-d descriptors but the embedding takes "
                f"{in_dim}-d input (set embedding.init_args.input_dim or dim)"
            )
        self.model = SceneRetrievalModel(encoder, embedding)
        self.loss = loss if loss is not None else TripletLoss()
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.freeze_encoder = freeze_encoder
        self.level = level
        self.ks = list(ks or [1, 5, 10, 20])
        if init_from is not None:
            state = load_prefixed_state(init_from, ("model.encoder.", "encoder."))
            self.model.encoder.load_state_dict(state)
        if freeze_encoder:
            self.model.encoder.requires_grad_(False)
        self._val: dict[str, list[Tensor]] = {}

    @property
    def encoder(self) -> nn.Module:
        return self.model.encoder

    @property
    def embedding(self) -> nn.Module:
        return self.model.embedding

    def forward(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """CLS of graph 0 and graph 1 of every pair: `[B, D]`, `[B, D]`."""
        return self.model.embed_side(batch, 0), self.model.embed_side(batch, 1)

    def _labels(self, batch: Batch) -> Tensor:
        return scene_ids(list(batch.scene1), self.level).to(self.device)

    # -- steps --------------------------------------------------------------
    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        anchor, positive = self(batch)
        losses = self.loss(anchor, positive, labels=self._labels(batch))
        b = pair_count(batch)
        self.log("train/loss", losses["total"].mean(), batch_size=b, prog_bar=True)
        self.log("train/loss/d_ap", losses["d_ap"].mean(), batch_size=b)
        d_an = losses["d_an"][torch.isfinite(losses["d_an"])]
        if d_an.numel():
            self.log("train/loss/d_an", d_an.mean(), batch_size=b)
        return losses["total"].mean()

    def _eval_step(self, stage: str, batch: Batch) -> None:
        anchor, positive = self(batch)
        labels = self._labels(batch)
        losses = self.loss(anchor, positive, labels=labels)
        # logged at the epoch end, as one value over every loader (group)
        self._val.setdefault("loss", []).append(losses["total"].detach())
        for key, v in (("q", anchor), ("db", positive), ("id", labels)):
            self._val.setdefault(key, []).append(v.detach())
        self._val.setdefault("scan", []).append(
            scene_ids(list(batch.scene1), "scan").to(self.device)
        )

    def validation_step(
        self, batch: Batch, batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        self._eval_step("val", batch)

    def test_step(self, batch: Batch, batch_idx: int, dataloader_idx: int = 0) -> None:
        self._eval_step("test", batch)

    def predict_step(
        self, batch: Batch, batch_idx: int, dataloader_idx: int = 0
    ) -> dict[str, Any]:
        anchor, positive = self(batch)
        return {"scene_embedding0": anchor, "scene_embedding1": positive}

    def _gather(self, x: Tensor) -> Tensor:
        """Concatenate per-rank rows `[n_rank, ...]` over ranks (sizes may differ)."""
        if self._trainer is None or self.trainer.world_size <= 1:
            return x
        n = torch.tensor([x.shape[0]], device=x.device)
        sizes = self.all_gather(n).view(-1)
        pad = int(sizes.max()) - x.shape[0]
        if pad:
            x = torch.cat([x, x.new_zeros(pad, *x.shape[1:])])
        g = self.all_gather(x)  # [world, n_max, ...]
        return torch.cat([g[r, : int(s)] for r, s in enumerate(sizes.tolist())])

    def _log_recall(self, stage: str) -> None:
        if not self._val:
            return
        v = {k: self._gather(torch.cat(xs)) for k, xs in self._val.items()}
        self._val = {}
        # one database entry per scene (a room by its _00 scan graph)
        rows, target = database_rows(v["scan"], v["id"])
        db = v["db"][rows]
        recall = recall_at_k(v["q"], db, target, self.ks)
        self.log(f"{stage}/loss", v["loss"].mean(), sync_dist=False)
        for k, r in recall.items():
            self.log(f"{stage}/recall@{k}", r, prog_bar=k == 1, sync_dist=False)
        self.log(f"{stage}/database_size", float(db.shape[0]), sync_dist=False)

    def on_validation_epoch_start(self) -> None:
        self._val = {}

    def on_validation_epoch_end(self) -> None:
        self._log_recall("val")

    def on_test_epoch_start(self) -> None:
        self._val = {}

    def on_test_epoch_end(self) -> None:
        self._log_recall("test")

    def on_train_epoch_start(self) -> None:
        if self.freeze_encoder:
            self.model.encoder.eval()

    # -- checkpoints ----------------------------------------------------------
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Store the plain model config (read by
        :func:`sga.pipelines.retrieval_eval.load_retrieval_model`) and the torch RNG
        state (resumed runs draw the same dropout masks)."""
        save_rng(checkpoint)
        stamp(checkpoint)
        hp = self.hparams
        if "encoder" in hp and "embedding" in hp:
            data = data_config(self.trainer)
            checkpoint["sga_retrieval_config"] = {
                "encoder": hp["encoder"],
                "embedding": hp["embedding"],
                "level": self.level,
                "data": data,
            }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        load_rng(checkpoint)

    def configure_optimizers(self) -> Any:
        params = [p for p in self.parameters() if p.requires_grad]
        opt = self.optimizer_factory(params)
        if self.scheduler_factory is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": self.scheduler_factory(opt)}
