"""`sga.Aligner`: align two scene graphs with a trained (or untrained) model.

M/N: nodes of graph 0/1. No Trainer needed: a notebook or a robot calls
``Aligner.load(ckpt).match(graph0, graph1)``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch
import yaml
from torch import Tensor, nn
from torch_geometric.data import Data

from sga.allocators import allocate, allocator_params
from sga.checkpoint import (
    CheckpointError,
    build_components,
    load_weights,
    model_config,
    probe_fit,
    read_checkpoint,
    state_dict,
)
from sga.config import resolve_config
from sga.data.errors import DataError
from sga.data.graph import graph_data
from sga.data.pair import GraphPair, collate, to_graph_pair
from sga.data.scene_graph import (
    KNN_K,
    KNN_MAX_DIST,
    SceneGraph,
    shared_modalities,
)
from sga.hardware import bf16_support
from sga.index.database import Database, build_database, match_candidates
from sga.models.pair_model import PairModel


def _load_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML config; a string value that names a .yaml file is read too."""
    doc = yaml.safe_load(path.read_text()) or {}
    for key, value in list(doc.items()):
        if isinstance(value, str) and value.endswith((".yaml", ".yml")):
            doc[key] = _load_yaml((path.parent / value).resolve())
    return doc


def _init_args(module: nn.Module, spec: dict) -> dict[str, Any]:
    """The init_args of a built encoder with its feature dims filled in."""
    args = dict(spec.get("init_args") or {})
    for dim in ("vl_dim", "text_dim"):
        if hasattr(module, dim):
            args.setdefault(dim, getattr(module, dim))
    return args


def set_matcher_dtype(
    model: nn.Module, dtype: torch.dtype | None, check: bool = True
) -> torch.dtype:
    """Convert the matcher to `dtype` (None: leave it); with `check`, a bf16 that
    is not native on the matcher's device is refused with a warning (the matcher
    keeps its dtype). Returns the matcher's dtype."""
    param = next(model.matcher.parameters(), None)
    current = torch.float32 if param is None else param.dtype
    if dtype is None:
        return current
    if check and dtype == torch.bfloat16:
        ok, why = bf16_support(torch.device("cpu") if param is None else param.device)
        if not ok:
            warnings.warn(
                f"bf16 is not native here ({why}): it would be several times"
                " slower, so the matcher stays float32",
                stacklevel=3,
            )
            return current
    model.matcher.to(dtype)
    return dtype


class Aligner:
    """Encoder + matcher + allocator for two :class:`~sga.data.SceneGraph`s.

    Args:
        model: a :class:`sga.models.PairModel` (encoder + matcher).
        config: the model config it was built from (kept in saved files).
        k: neighbours of the kNN edges built for the graphs.
        max_dist: longest kNN edge in metres.
        allocators: `{name: params}`, the default parameters of each allocator
            (:func:`sga.allocators.allocator_params`; a checkpoint stores those
            its model was validated with); allocators not named take
            :data:`sga.allocators.dispatch.DEFAULT_PARAMS`.
        matcher_dtype: run the matcher in this dtype, e.g. ``torch.bfloat16`` for
            fast CPU inference (the encoder and the scores stay float32; the
            given model's matcher is converted in place); None = the parameters'
            dtype. bf16 is used only where it is native
            (:func:`sga.hardware.bf16_support`: AVX512-BF16/AMX CPUs, bf16
            GPUs); elsewhere it is several times slower, so the matcher stays
            float32 with a warning, unless `check_dtype` is False.
        check_dtype: check that a bf16 `matcher_dtype` is native here.
    """

    def __init__(
        self,
        model: nn.Module,
        config: dict[str, Any] | None = None,
        k: int = KNN_K,
        max_dist: float | None = KNN_MAX_DIST,
        allocators: dict[str, dict[str, float] | None] | None = None,
        matcher_dtype: torch.dtype | None = None,
        check_dtype: bool = True,
    ) -> None:
        set_matcher_dtype(model, matcher_dtype, check_dtype)
        self.model = model.eval()
        self.config = config or {}
        self.k, self.max_dist = k, max_dist
        self.allocators = allocator_params(
            {"mnn": None, "mcf": None, **(allocators or {})}
        )

    # -- construction -------------------------------------------------------
    @classmethod
    def from_model_config(
        cls,
        model_cfg: dict[str, Any],
        data_cfg: dict | None = None,
        trusted: bool = True,
        source: str | None = None,
    ) -> Aligner:
        """Build (untrained) from the `model` section of a config.

        Args:
            model_cfg: `{"init_args": {"encoder": ..., "matcher": ...,
                "allocators": ...}}` (or the init_args themselves; a format-1/2
                checkpoint's `mnn_threshold` is read as the MNN threshold).
            data_cfg: the data section (feature dims, `k`, `max_dist`).
            trusted: the user's own config (any importable class); False for a
                checkpoint's stored config (sga's registry only).
            source: file named in errors.

        Raises:
            CheckpointError: a component that is missing, outside the registry
                (untrusted) or does not accept its arguments.
        """
        init = dict(model_cfg.get("init_args", model_cfg))
        key = "sga_model_config" if not trusted else "model.init_args"
        cfg = {**init, "data": dict(data_cfg or {})}
        parts, specs = build_components(
            cfg, ("encoder", "matcher"), source, key, trusted
        )
        data = cfg["data"]  # type-checked by build_components
        allocators = init.get("allocators")
        field = f"{key}.allocators"
        if allocators is None and "mnn_threshold" in init:  # formats 1 and 2
            allocators = {"mnn": {"threshold": init["mnn_threshold"]}}
            field = f"{key}.mnn_threshold"
        try:
            allocators = allocator_params(allocators)
        except ValueError as e:
            raise CheckpointError(str(e), path=source, field=field) from None
        model = PairModel(parts["encoder"], parts["matcher"])
        linked = {
            "encoder": {
                "class_path": specs["encoder"]["class_path"],
                "init_args": _init_args(parts["encoder"], specs["encoder"]),
            },
            "matcher": specs["matcher"],
            "allocators": allocators,
            "k": data.get("k", KNN_K),
            "max_dist": data.get("max_dist", KNN_MAX_DIST),
        }
        return cls(
            model,
            linked,
            k=linked["k"],
            max_dist=linked["max_dist"],
            allocators=allocators,
        )

    @classmethod
    def from_config(cls, path: str | os.PathLike, **data_overrides: Any) -> Aligner:
        """Build an untrained aligner from a training config (e.g. `h_dgsa.yaml`)."""
        doc = _load_yaml(Path(resolve_config(str(path))))
        if "model" not in doc:
            raise DataError(
                "config has no model section", path=str(path), field="model"
            )
        data = {**(doc.get("data") or {}), **data_overrides}
        return cls.from_model_config(doc["model"], data, source=str(path))

    @classmethod
    def load(
        cls,
        ckpt_path: str | os.PathLike,
        map_location: str = "cpu",
        matcher_dtype: torch.dtype | None = None,
        check_dtype: bool = True,
    ) -> Aligner:
        """Load a checkpoint written by `sga.fit` through :mod:`sga.checkpoint`
        (weights_only, registry-only classes); `matcher_dtype` and `check_dtype`
        as in :class:`Aligner`.

        Raises:
            CheckpointError: (a :class:`DataError`) naming the file and field for
                an untrusted class path or config that does not fit the weights.
        """
        path = str(ckpt_path)
        ckpt = read_checkpoint(path, map_location)
        cfg = model_config(ckpt, "sga_model_config", path)
        state = state_dict(ckpt, path)

        def build() -> Aligner:
            return cls.from_model_config(
                {"init_args": cfg}, cfg.get("data"), trusted=False, source=path
            )

        probe_fit(lambda: build().model, state, path)  # sizes, before memory
        aligner = build()
        load_weights(aligner.model, state, path)
        set_matcher_dtype(aligner.model, matcher_dtype, check_dtype)
        for key in ("train_epoch_time_s", "train_pairs_per_epoch"):
            if isinstance(cfg.get(key), int | float):
                aligner.config[key] = cfg[key]
        return aligner

    # -- inference ----------------------------------------------------------
    @property
    def mnn_threshold(self) -> float:
        """The MNN threshold this aligner uses by default."""
        return self.allocators["mnn"]["threshold"]

    @property
    def dims(self) -> tuple[int | None, int | None]:
        """(vl_dim, text_dim) the encoder expects."""
        args = self.config.get("encoder", {}).get("init_args", {})
        return args.get("vl_dim", 256), args.get("text_dim", 384)

    def modalities(self, graph0: SceneGraph, graph1: SceneGraph) -> list[str]:
        """The feature modalities the model reads in both graphs (of vl, text;
        the box size is always read when the encoder uses it)."""
        return shared_modalities(graph0, graph1, self.model.modalities)

    def _check(self, name: str, graph: SceneGraph) -> None:
        """Refuse features of the wrong width, or missing ones the model cannot
        read as absent."""
        for field, dim in zip(("vl", "text"), self.dims, strict=True):
            if field not in self.model.modalities:
                continue  # the encoder does not read it (feature ablation)
            if not graph.has(field):
                if self.model.learn_missing:
                    continue
                raise DataError(
                    f"{name} has no {field} features and this checkpoint was"
                    " trained without modality dropout (learn_missing); use a"
                    " checkpoint trained with it (make demo's) or zero-shot",
                    field=field,
                    path=graph.meta.get("source"),
                )
            x = getattr(graph, field)
            if x.shape[1] != dim:
                raise DataError(
                    f"{name} has {field} dimension {x.shape[1]}, the model"
                    f" expects {dim}",
                    field=field,
                    path=graph.meta.get("source"),
                )

    def _widths(self) -> dict[str, int]:
        vl_dim, text_dim = self.dims
        return {"vl": vl_dim, "text": text_dim}

    def pair(self, graph0: SceneGraph, graph1: SceneGraph) -> GraphPair:
        """The GraphPair the model sees for two graphs (kNN edges built here).

        A graph may lack VL or text features when the encoder was trained to
        read them as absent (``learn_missing``, modality dropout).

        Raises:
            DataError: features of the wrong width, or missing ones the model
                cannot read as absent.
        """
        self._check("graph0", graph0)
        self._check("graph1", graph1)
        return to_graph_pair(
            graph0, graph1, k=self.k, max_dist=self.max_dist, dims=self._widths()
        )

    def graph_data(self, graph: SceneGraph) -> Data:
        """One graph as the model sees it (:func:`sga.data.graph.graph_data`, this
        aligner's kNN edges and feature checks): what a scene index stores and a
        query is.

        Raises:
            DataError: as :meth:`pair`.
        """
        self._check("graph", graph)
        return graph_data(graph, self.k, self.max_dist, dims=self._widths())

    @torch.no_grad()
    def match(
        self,
        graph0: SceneGraph,
        graph1: SceneGraph,
        allocator: Literal["mnn", "mcf"] = "mcf",
        **params: Any,
    ) -> dict[str, Tensor]:
        """Match the nodes of `graph0` to those of `graph1`.

        Args:
            graph0: graph A.
            graph1: graph B.
            allocator: ``"mcf"`` or ``"mnn"``.
            **params: allocator parameters; those not given take the aligner's
                (:attr:`allocators`).

        Returns:
            `matches0` long `[M]` (index into graph 1, -1 = none) and `scores`
            `[M+1, N+1]` (match probabilities, dustbin last).
        """
        batch = collate([self.pair(graph0, graph1)])
        out, dense = self.model(batch)
        scores = out.pop("log_assignment").exp_()  # in place: one [M+1, N+1]
        del out  # the matcher's [M, N] similarity
        pred = allocate(
            allocator,
            scores,
            dense["pos0"],
            dense["pos1"],
            dense["mask0"],
            dense["mask1"],
            **{**self.allocators.get(allocator, {}), **params},
        )
        return {"matches0": pred[0], "scores": scores[0]}

    @torch.no_grad()
    def database(self, graphs: Sequence[SceneGraph]) -> Database:
        """`graphs` encoded once (:func:`sga.index.build_database`): what
        :meth:`match_many` matches a graph against, again and again."""
        return build_database(self.model, [self.graph_data(g) for g in graphs])

    @torch.no_grad()
    def match_many(
        self,
        graph0: SceneGraph,
        graphs1: Sequence[SceneGraph] | Database,
        allocator: Literal["mnn", "mcf"] = "mcf",
        *,
        query: tuple[Data, tuple[Tensor, Tensor, Tensor]] | None = None,
        **params: Any,
    ) -> list[dict[str, Tensor]]:
        """:meth:`match` of `graph0` against each of `graphs1` (or of a
        :meth:`database` of them, encoded once) in one batch of pairs through
        the matcher: a frame against its place candidates. The same results as
        :meth:`match` per graph, up to float rounding (tested). `query`: the
        frame's :meth:`graph_data` and its node descriptors
        (:func:`sga.index.database.encode_query`) when already computed.

        Returns:
            Per graph of `graphs1`, what :meth:`match` returns: `matches0` `[M]`
            and `scores` `[M+1, N_k+1]` (the pair's own sizes, dustbin last).
        """
        db = graphs1 if isinstance(graphs1, Database) else self.database(graphs1)
        data, desc = query if query is not None else (self.graph_data(graph0), None)
        return match_candidates(
            self.model,
            data,
            db,
            torch.arange(len(db)),
            allocator,
            {**self.allocators.get(allocator, {}), **params},
            query_desc=desc,
        )
