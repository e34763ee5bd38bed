"""`sga.Aligner`: align two scene graphs with a trained (or untrained) model.

M/N: nodes of graph 0/1. No Trainer needed: a notebook or a robot calls
``Aligner.load(ckpt).match(graph0, graph1)``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import torch
import yaml
from torch import Tensor, nn

from sga.allocators import allocate
from sga.data.errors import DataError
from sga.data.interop import to_graph_pair
from sga.data.pair import GraphPair, collate
from sga.data.scene_graph import SceneGraph


def instantiate(config: dict[str, Any]) -> Any:
    """Build an object from a `{"class_path": ..., "init_args": {...}}` dict.

    Nested dicts with a `class_path` are built first, as jsonargparse does.
    """
    import importlib

    def build(v: Any) -> Any:
        if isinstance(v, dict) and "class_path" in v:
            return instantiate(v)
        if isinstance(v, dict):
            return {k: build(x) for k, x in v.items()}
        if isinstance(v, list):
            return [build(x) for x in v]
        return v

    path = config["class_path"]
    module, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    return cls(**{k: build(v) for k, v in (config.get("init_args") or {}).items()})


def _load_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML config; a string value that names a .yaml file is read too."""
    doc = yaml.safe_load(path.read_text()) or {}
    for key, value in list(doc.items()):
        if isinstance(value, str) and value.endswith((".yaml", ".yml")):
            doc[key] = _load_yaml((path.parent / value).resolve())
    return doc


class Aligner:
    """Encoder + matcher + allocator for two :class:`~sga.data.SceneGraph`s.

    Args:
        model: a :class:`sga.lit.PairModel` (encoder + matcher).
        config: the model config it was built from (kept in saved files).
        k: neighbours of the kNN edges built for the graphs.
        max_dist: longest kNN edge in metres.
        mnn_threshold: default MNN threshold.
        matcher_dtype: run the matcher in this dtype, e.g. ``torch.bfloat16`` for
            fast CPU inference (the encoder and the scores stay float32; the
            given model's matcher is converted in place); None = the parameters'
            dtype.
    """

    def __init__(
        self,
        model: nn.Module,
        config: dict[str, Any] | None = None,
        k: int = 4,
        max_dist: float | None = 3.0,
        mnn_threshold: float = 0.2,
        matcher_dtype: torch.dtype | None = None,
    ) -> None:
        if matcher_dtype is not None:
            model.matcher.to(matcher_dtype)
        self.model = model.eval()
        self.config = config or {}
        self.k, self.max_dist = k, max_dist
        self.mnn_threshold = mnn_threshold

    # -- construction -------------------------------------------------------
    @classmethod
    def from_model_config(
        cls, model_cfg: dict[str, Any], data_cfg: dict | None = None
    ) -> Aligner:
        """Build (untrained) from the `model` section of a config."""
        from sga.models.pair import PairModel

        init = dict(model_cfg.get("init_args", model_cfg))
        data_cfg = data_cfg or {}
        enc = {
            "class_path": init["encoder"]["class_path"],
            "init_args": dict(init["encoder"].get("init_args") or {}),
        }
        for dim in ("vl_dim", "text_dim"):
            if dim in data_cfg:
                enc["init_args"][dim] = data_cfg[dim]
        mat = {
            "class_path": init["matcher"]["class_path"],
            "init_args": dict(init["matcher"].get("init_args") or {}),
        }
        if "out_dim" in enc["init_args"]:
            mat["init_args"]["dim"] = enc["init_args"]["out_dim"]
        model = PairModel(instantiate(enc), instantiate(mat))
        cfg = {
            "encoder": enc,
            "matcher": mat,
            "mnn_threshold": init.get("mnn_threshold", 0.2),
            "k": data_cfg.get("k", 4),
            "max_dist": data_cfg.get("max_dist", 3.0),
        }
        return cls(
            model,
            cfg,
            k=cfg["k"],
            max_dist=cfg["max_dist"],
            mnn_threshold=cfg["mnn_threshold"],
        )

    @classmethod
    def from_config(cls, path: str | os.PathLike, **data_overrides: Any) -> Aligner:
        """Build an untrained aligner from a training config (e.g. `h_dgsa.yaml`)."""
        from sga.fit import resolve_config

        doc = _load_yaml(Path(resolve_config(str(path))))
        if "model" not in doc:
            raise DataError(
                "config has no model section", path=str(path), field="model"
            )
        data = {**(doc.get("data") or {}), **data_overrides}
        return cls.from_model_config(doc["model"], data)

    @classmethod
    def load(
        cls,
        ckpt_path: str | os.PathLike,
        map_location: str = "cpu",
        matcher_dtype: torch.dtype | None = None,
    ) -> Aligner:
        """Load a checkpoint written by `sga.fit` (read with `weights_only=True`);
        `matcher_dtype` as in :class:`Aligner`."""
        path = Path(ckpt_path)
        try:
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
        except FileNotFoundError:
            raise DataError("checkpoint not found", path=str(path)) from None
        except Exception as e:  # noqa: BLE001 (torch raises many kinds here)
            raise DataError(
                f"not a loadable checkpoint ({type(e).__name__}: {e})", path=str(path)
            ) from None
        cfg = ckpt.get("sga_model_config")
        if cfg is None:
            raise DataError(
                "checkpoint carries no sga model config (was it written by sga.fit?)",
                path=str(path),
                field="sga_model_config",
            )
        aligner = cls.from_model_config({"init_args": cfg}, cfg.get("data", {}))
        state = {
            k[len("model.") :]: v
            for k, v in ckpt["state_dict"].items()
            if k.startswith("model.")
        }
        aligner.model.load_state_dict(state)
        if matcher_dtype is not None:
            aligner.model.matcher.to(matcher_dtype)
        for key in ("train_epoch_time_s", "train_pairs_per_epoch"):
            if cfg.get(key) is not None:
                aligner.config[key] = cfg[key]
        return aligner

    # -- inference ----------------------------------------------------------
    @property
    def dims(self) -> tuple[int | None, int | None]:
        """(vl_dim, text_dim) the encoder expects."""
        args = self.config.get("encoder", {}).get("init_args", {})
        return args.get("vl_dim", 256), args.get("text_dim", 384)

    def pair(self, graph0: SceneGraph, graph1: SceneGraph) -> GraphPair:
        """The GraphPair the model sees for two graphs (kNN edges built here)."""
        vl_dim, text_dim = self.dims
        for name, g in (("graph0", graph0), ("graph1", graph1)):
            for field, dim in (("vl", vl_dim), ("text", text_dim)):
                x = getattr(g, field)
                if x is None or x.shape[1] != dim:
                    got = None if x is None else x.shape[1]
                    raise DataError(
                        f"{name} has {field} dimension {got}, the model expects {dim}",
                        field=field,
                        path=g.meta.get("source"),
                    )

        return to_graph_pair(graph0, graph1, k=self.k, max_dist=self.max_dist)

    @torch.no_grad()
    def match(
        self,
        graph0: SceneGraph,
        graph1: SceneGraph,
        allocator: Literal["mnn", "mcf"] = "mcf",
        **params: Any,
    ) -> dict[str, Tensor]:
        """Match the nodes of `graph0` to those of `graph1`.

        Returns:
            `matches0` long `[M]` (index into graph 1, -1 = none) and `scores`
            `[M+1, N+1]` (match probabilities, dustbin last).
        """
        batch = collate([self.pair(graph0, graph1)])
        out, dense = self.model(batch)
        scores = out["log_assignment"].exp()
        if allocator == "mnn":
            params.setdefault("threshold", self.mnn_threshold)
        pred = allocate(
            allocator,
            scores,
            dense["pos0"],
            dense["pos1"],
            dense["mask0"],
            dense["mask1"],
            **params,
        )
        return {"matches0": pred[0], "scores": scores[0]}
