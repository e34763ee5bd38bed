"""Thin LightningModules around the plain models. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

import time
import warnings
from typing import Any

import lightning as L
import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor, nn
from torch_geometric.data import Batch

from sga.allocators import allocate, allocator_params
from sga.allocators.tuning import TUNE_TRIALS, tune
from sga.checkpoint import read_checkpoint, stamp, state_dict
from sga.data.pair import check_modality_probs, drop_modalities, pair_count
from sga.lit._checkpoint import CheckedLoad, data_config, load_rng, save_rng
from sga.metrics import MatchingMetrics
from sga.models.pair_model import PairModel

LOGGED_METRICS = (
    "accuracy",
    "precision",
    "recall",
    "f1",
    "recall_strict",
    "m2o_recall",
    "m2o_f1",
)


def _is_plain(v: Any) -> bool:
    """True for JSON-like data (what weights_only checkpoints may hold)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return True
    if isinstance(v, (list, tuple)):
        return all(_is_plain(x) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _is_plain(x) for k, x in v.items())
    return False


def _adamw(params: Any) -> torch.optim.Optimizer:
    return torch.optim.AdamW(params, lr=2e-4)


def load_prefixed_state(
    path: str, prefixes: tuple[str, ...] = ("model.",)
) -> dict[str, Tensor]:
    """The tensors of a checkpoint's state_dict under the first prefix that has any,
    with the prefix stripped (read by :func:`sga.checkpoint.read_checkpoint`)."""
    return state_dict(read_checkpoint(path), str(path), prefixes)


def _train_pairs(trainer: Any) -> int | None:
    """Pairs per training epoch (None when unknown)."""
    try:
        return len(trainer.train_dataloader.dataset)
    except (AttributeError, TypeError):
        return None


def probabilities(out: dict[str, Tensor]) -> Tensor:
    """Assignment probabilities `[B, M+1, N+1]` (dustbin last) from a matcher output."""
    return out["log_assignment"].exp()


class AlignmentModule(CheckedLoad, L.LightningModule):
    """Node matching: encoder + matcher trained with a matching loss.

    Validation and test report matching metrics per data group (self, cross,
    open_vocab, subscan) and per configured allocator. The first allocator is the
    primary one: its metrics are logged as `val/<group>/<metric>` and `val/f1`
    (the mean F1 over groups, what checkpointing monitors), those of the others
    as `val/<allocator>/<group>/<metric>` and `val/<allocator>/f1`. Prediction
    uses the primary allocator.

    Args:
        encoder: node encoder (FFN, T-GNN, DGSA).
        matcher: CosineMatcher (L), LightGlue3D (H) or OptimalTransportMatcher
            (the SG-Reg-style baseline).
        loss: InfoNCELoss (L) or AssignmentNLLLoss (H).
        optimizer: optimizer factory (default AdamW, lr 2e-4).
        scheduler: optional LR scheduler factory.
        allocators: `{name: params}` of the allocators run on validation and
            test, e.g. `{"mnn": {"threshold": 0.2}, "mcf": {}}` (paper: MNN
            threshold 0.2 for H, 0.1 for L); missing parameters take
            :data:`sga.allocators.dispatch.DEFAULT_PARAMS`. None = MNN alone.
            Stored in checkpoints: :class:`~sga.pipelines.aligner.Aligner` uses
            them as its defaults.
        init_from: path of a trained AlignmentModule checkpoint whose weights
            (`model.*`, strict but for the stand-ins of ``learn_missing``, which
            a model trained without it lacks) start this model, read with
            weights_only=True (fine-tuning; `--ckpt_path` instead resumes a run).
        modality_dropout: `{modality: probability}` of dropping the VL (`vl`) or
            the text (`text`) features of both graphs of a training pair (at most
            one per pair; :func:`sga.data.pair.drop_modalities`), e.g.
            `{"vl": 0.3, "text": 0.1}`. Needs an encoder with ``learn_missing``.
            None = off (the paper).
        tune_allocators: Optuna trials per allocator that choose its parameters
            for F1 on the validation set at the end of every validation epoch
            (:func:`sga.allocators.tuning.tune`, the first trial being the
            current parameters); the validation metrics are then those of the
            chosen parameters, and the checkpoint stores them with the weights,
            so that the `paper` evaluation protocol and :class:`sga.Aligner`
            use parameters that fit this model's score scale (the paper tunes
            every method's thresholds with Optuna). Validation then runs the
            allocators once per epoch on the cached scores, not per batch. 0 =
            off: `allocators` as given.
    """

    def __init__(
        self,
        encoder: nn.Module,
        matcher: nn.Module,
        loss: nn.Module,
        optimizer: OptimizerCallable = _adamw,
        scheduler: LRSchedulerCallable | None = None,
        allocators: dict[str, dict[str, float] | None] | None = None,
        init_from: str | None = None,
        modality_dropout: dict[str, float] | None = None,
        tune_allocators: int = TUNE_TRIALS,
    ) -> None:
        super().__init__()
        # Under LightningCLI the hyper-parameters are the plain config (class_path
        # dicts); objects passed directly are dropped so that checkpoints hold
        # plain data only and load with weights_only=True.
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
        self.model = PairModel(encoder, matcher)
        if init_from is not None:  # e.g. fine-tune an F2S model on S2S
            state = load_prefixed_state(init_from, ("model.",))
            result = self.model.load_state_dict(state, strict=False)
            # only the learned stand-ins of absent features may be new (a model
            # trained without modality dropout, fine-tuned with it)
            new = [k for k in result.missing_keys if ".missing_" not in k]
            if new or result.unexpected_keys:  # as a strict load_state_dict does
                raise RuntimeError(
                    f"init_from {init_from}: missing {new}, unexpected "
                    f"{result.unexpected_keys}"
                )
        self.modality_dropout = check_modality_probs(modality_dropout or {})
        for name in self.modality_dropout:
            if name not in self.model.modalities:
                raise ValueError(f"modality_dropout drops {name}: the encoder has none")
            if not self.model.learn_missing:
                raise ValueError("modality_dropout needs an encoder with learn_missing")
        if getattr(matcher, "learn_dustbin", False) and not getattr(
            loss, "trains_assignment", True
        ):
            raise ValueError(
                f"{type(loss).__name__} does not read the assignment, so the "
                f"{type(matcher).__name__}'s learnable dustbins would get no gradient"
                " (and DDP would stop on them): give the matcher learn_dustbin: false"
                " or the loss assignment_weight > 0"
            )
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.allocators = allocator_params(allocators)
        self.primary = next(iter(self.allocators))
        if tune_allocators < 0:
            raise ValueError(f"tune_allocators must be >= 0, got {tune_allocators}")
        self.tune_trials = tune_allocators
        # group -> cached (scores, dense) of the validation epoch (with tuning)
        self._val_cache: dict[str, list[tuple[Tensor, dict[str, Tensor]]]] = {}
        # (stage, allocator, group) -> metric; created on first use on the
        # module's device (their states are not part of the checkpoint)
        self.metrics: dict[tuple[str, str, str], MatchingMetrics] = {}
        self._group_names: dict[str, list[str]] = {}
        self._epoch_start = 0.0
        self._epoch_time_s: float | None = None

    # -- helpers ------------------------------------------------------------
    def forward(self, batch: Batch) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        return self.model(batch)

    def _loss(
        self, out: dict[str, Tensor], dense: dict[str, Tensor]
    ) -> dict[str, Tensor]:
        return self.loss(out, dense["matches0"], dense["mask0"], dense["mask1"])

    def group_name(self, stage: str, dataloader_idx: int) -> str:
        """Name of a val/test loader (its data group), e.g. "cross"."""
        names = self._group_names.get(stage)
        if names is None:
            dm = getattr(self.trainer, "datamodule", None)
            split = {"val": "validation", "test": "test"}[stage]
            try:
                names = dm.group_names(split) if dm is not None else []
            except Exception:  # noqa: BLE001 (loaders given without a datamodule)
                names = []
            self._group_names[stage] = names
        return (
            names[dataloader_idx]
            if dataloader_idx < len(names)
            else f"set{dataloader_idx}"
        )

    def metric(self, stage: str, group: str, allocator: str) -> MatchingMetrics:
        """The metric object of one stage/group/allocator (created on first use)."""
        key = (stage, allocator, group)
        if key not in self.metrics:
            self.metrics[key] = MatchingMetrics().to(self.device)
        return self.metrics[key]

    def allocate(self, name: str, scores: Tensor, dense: dict[str, Tensor]) -> Tensor:
        """matches0 `[B, M]` of allocator `name` with its configured parameters."""
        return allocate(
            name,
            scores,
            dense["pos0"],
            dense["pos1"],
            dense["mask0"],
            dense["mask1"],
            **self.allocators[name],
        )

    # -- steps --------------------------------------------------------------
    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        if self.modality_dropout:
            batch = drop_modalities(batch, self.modality_dropout)
        out, dense = self(batch)
        losses = self._loss(out, dense)
        b = pair_count(batch)
        for k, v in losses.items():
            self.log(
                f"train/loss/{k}" if k != "total" else "train/loss",
                v.mean(),
                batch_size=b,
                prog_bar=k == "total",
                sync_dist=False,
            )
        opt = (
            self.trainer.optimizers[0]
            if self._trainer is not None and self.trainer.optimizers
            else None
        )
        if opt is not None:
            self.log("train/lr", opt.param_groups[0]["lr"], batch_size=b)
        return losses["total"].mean()

    def _eval_step(self, stage: str, batch: Batch, dataloader_idx: int) -> None:
        out, dense = self(batch)
        scores = probabilities(out)
        group = self.group_name(stage, dataloader_idx)
        losses = self._loss(out, dense)
        self.log(
            f"{stage}/{group}/loss",
            losses["total"].mean(),
            batch_size=pair_count(batch),
            add_dataloader_idx=False,
            sync_dist=True,
        )
        if stage == "val" and self.tune_trials:  # allocated at the epoch's end
            keys = ("pos0", "pos1", "mask0", "mask1", "matches0")
            kept = {k: dense[k].detach().cpu() for k in keys}
            self._val_cache.setdefault(group, []).append((scores.detach().cpu(), kept))
            return
        for name in self.allocators:
            pred = self.allocate(name, scores.detach(), dense)
            metric = self.metric(stage, group, name)
            metric.update(pred, dense["matches0"], dense["mask0"])

    def _tune_and_allocate(self) -> None:
        """Choose the allocators' parameters on the cached validation scores (not
        in the sanity check), then feed the validation metrics with them."""
        cache, self._val_cache = self._val_cache, {}
        sanity = self._trainer is not None and self.trainer.sanity_checking
        if not sanity and cache:
            chained = [c for group in cache.values() for c in group]
            for name in self.allocators:
                params, _ = tune(name, chained, self.tune_trials, self.allocators[name])
                if self._trainer is not None:  # one choice for every DDP rank
                    params = self.trainer.strategy.broadcast(params, src=0)
                self.allocators[name] = params
                for k, v in params.items():
                    self.log(f"val/{name}/{k}", float(v), sync_dist=False)
        for group, batches in cache.items():
            for name in self.allocators:
                metric = self.metric("val", group, name)
                for scores, dense in batches:
                    dense = {k: v.to(self.device) for k, v in dense.items()}
                    pred = self.allocate(name, scores.to(self.device), dense)
                    metric.update(pred, dense["matches0"], dense["mask0"])

    def validation_step(
        self, batch: Batch, batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        self._eval_step("val", batch, dataloader_idx)

    def test_step(self, batch: Batch, batch_idx: int, dataloader_idx: int = 0) -> None:
        self._eval_step("test", batch, dataloader_idx)

    def predict_step(
        self, batch: Batch, batch_idx: int, dataloader_idx: int = 0
    ) -> dict[str, Any]:
        out, dense = self(batch)
        scores = probabilities(out)
        pred = self.allocate(self.primary, scores, dense)
        return {"scores": scores, "matches0": pred, "mask0": dense["mask0"]}

    def _log_metrics(self, stage: str) -> None:
        f1s: dict[str, list[Tensor]] = {}
        for (st, alloc, group), m in self.metrics.items():
            if st != stage or not m.update_called:
                continue
            values = m.compute()
            prefix = (
                f"{stage}/{group}"
                if alloc == self.primary
                else f"{stage}/{alloc}/{group}"
            )
            for name in LOGGED_METRICS:
                if name in values:
                    self.log(f"{prefix}/{name}", values[name].float(), sync_dist=False)
            f1s.setdefault(alloc, []).append(values["f1"])
            m.reset()
        for alloc, vals in f1s.items():
            name = f"{stage}/f1" if alloc == self.primary else f"{stage}/{alloc}/f1"
            self.log(name, torch.stack(vals).float().mean(), prog_bar=True)

    def on_validation_epoch_end(self) -> None:
        if self.tune_trials:
            self._tune_and_allocate()
        self._log_metrics("val")

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

    def on_train_epoch_start(self) -> None:
        self._epoch_start = time.perf_counter()

    def on_train_epoch_end(self) -> None:
        self._epoch_time_s = time.perf_counter() - self._epoch_start
        self.log("train/epoch_time_s", self._epoch_time_s)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Store the plain model config (for :meth:`sga.Aligner.load`) and the torch
        RNG state (so a resumed run draws the same dropout masks)."""
        save_rng(checkpoint)
        stamp(checkpoint)
        hp = self.hparams
        if "encoder" in hp and "matcher" in hp:
            data = data_config(self.trainer)
            checkpoint["sga_model_config"] = {
                "encoder": hp["encoder"],
                "matcher": hp["matcher"],
                "allocators": self.allocators,
                "data": data,
                "train_epoch_time_s": self._epoch_time_s,
                "train_pairs_per_epoch": _train_pairs(self.trainer),
            }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        load_rng(checkpoint)
        config = checkpoint.get("sga_model_config")
        stored = config.get("allocators") if isinstance(config, dict) else None
        if (
            self.tune_trials
            and isinstance(stored, dict)
            and stored.keys() == self.allocators.keys()
        ):
            # a resumed run continues from the parameters chosen so far (checked;
            # the configured order, i.e. the primary allocator, is kept)
            self.allocators = allocator_params({k: stored[k] for k in self.allocators})

    def configure_optimizers(self) -> Any:
        opt = self.optimizer_factory(self.parameters())
        if self.scheduler_factory is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": self.scheduler_factory(opt)}
