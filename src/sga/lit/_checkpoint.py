"""Checkpoint helpers shared by the LightningModules (plain data only)."""

from __future__ import annotations

import io
import warnings
from typing import Any

import torch

from sga.checkpoint import CheckpointError, check_model_specs, read_checkpoint


class CheckedLoad:
    """Mixin for LightningModules: ``load_from_checkpoint`` reads the file once
    with sga's checkpoint check (:func:`sga.checkpoint.read_checkpoint`: a class
    path outside sga's registry is refused, never imported; older formats are
    migrated) and hands Lightning that checked copy, not the file."""

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path: Any, *args: Any, **kwargs: Any):  # noqa: ANN206
        """Lightning's ``load_from_checkpoint`` on the checked copy (see the class).

        The module is first built on the ``meta`` device (no memory) and the
        weights checked against it, so a stored config of registered classes
        with hostile sizes fails before anything is allocated."""
        path = str(checkpoint_path)
        ckpt = read_checkpoint(checkpoint_path)
        check_model_specs(ckpt.get("hyper_parameters"), path, "hyper_parameters")
        buf = io.BytesIO()
        torch.save(ckpt, buf)
        try:
            with torch.device("meta"), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "copying into a meta parameter"
                buf.seek(0)
                super().load_from_checkpoint(buf, *args, **kwargs)
        except Exception as e:  # noqa: BLE001 (Lightning raises many kinds)
            if isinstance(e, CheckpointError):
                raise
            raise CheckpointError(
                f"the stored module does not fit its weights "
                f"({type(e).__name__}: {str(e)[:300]})",
                path=path,
                field="hyper_parameters",
            ) from None
        buf.seek(0)
        return super().load_from_checkpoint(buf, *args, **kwargs)


def save_rng(checkpoint: dict[str, Any]) -> None:
    """Store the torch RNG state, so a resumed run draws the same dropout masks."""
    checkpoint["sga_rng"] = {"cpu": torch.get_rng_state()}
    if torch.cuda.is_available():
        checkpoint["sga_rng"]["cuda"] = torch.cuda.get_rng_state_all()


def load_rng(checkpoint: dict[str, Any]) -> None:
    """Restore the RNG state written by :func:`save_rng` (if any)."""
    rng = checkpoint.get("sga_rng")
    if rng is not None:
        torch.set_rng_state(rng["cpu"])
        if "cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])


def data_config(trainer: Any) -> dict[str, Any]:
    """The data settings a model depends on (feature dims, kNN edges)."""
    dm = getattr(trainer, "datamodule", None)
    return {
        k: getattr(dm, k)
        for k in ("vl_dim", "text_dim", "k", "max_dist")
        if dm is not None and hasattr(dm, k)
    }
