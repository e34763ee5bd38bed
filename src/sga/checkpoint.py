"""The one checkpoint reader (and the format stamp its writers put in).

A checkpoint is a file people download and share, so it never chooses what code
runs (SECURITY.md):

- it is read with ``torch.load(..., weights_only=True)`` (plain containers and
  tensors only);
- every ``class_path``/``_class_path``/``_instantiator`` in its stored configs
  (``sga_model_config``, ``sga_retrieval_config``, ``hyper_parameters``,
  ``datamodule_hyper_parameters``) must be one of
  :data:`sga.config.CHECKPOINT_CLASS_PATHS`: anything else is refused with
  :class:`CheckpointError` naming the file and the class path, before anything
  is imported;
- models are rebuilt only through the registry of sga model components
  (:func:`sga.config.instantiate` with ``trusted=False``), and every mismatch
  between the stored config and the weights is a :class:`CheckpointError`
  naming the field.

``sga.fit fit|validate|test --ckpt_path`` and ``load_from_checkpoint`` of the
LightningModules run :func:`read_checkpoint` before Lightning sees the file.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from sga.config import (
    CHECKPOINT_CLASS_PATHS,
    CHECKPOINT_INSTANTIATORS,
    MODEL_COMPONENTS,
    ConfigError,
    component_spec,
    instantiate,
    link_model_config,
)
from sga.data.errors import DataError
from sga.data.safe_files import CHECKPOINT_MAX_BYTES, open_regular

# 1: sga.fit checkpoints before the stamp (same content, read as they are)
# 2: `sga_format_version` stamped by the LightningModules' on_save_checkpoint
# 3: `sga_model_config.allocators` ({name: params}) replaces `mnn_threshold`
#    (an older reader would silently take its default MNN threshold)
# 4: LightGlue3D's default dustbins became LightGlue's matchability; a stored
#    LightGlue3D config of format <= 3 without `dustbins` is read as
#    `dustbins: complement`, the form it was trained with (:func:`migrate`)
FORMAT_VERSION = 4
FORMAT_KEY = "sga_format_version"
CONFIG_KEYS = (
    "sga_model_config",
    "sga_retrieval_config",
    "hyper_parameters",
    "datamodule_hyper_parameters",
)
_MAX_CONFIG_DEPTH = 32


class CheckpointError(DataError):
    """A checkpoint that cannot be trusted or does not fit its own config."""


def stamp(checkpoint: dict[str, Any]) -> None:
    """Mark a checkpoint being written with this sga's :data:`FORMAT_VERSION`."""
    checkpoint[FORMAT_KEY] = FORMAT_VERSION


def check_class_paths(value: Any, path: str, where: str, depth: int = 0) -> None:
    """Refuse any class path in `value` outside the registry (nothing imported).

    Raises:
        CheckpointError: naming the file, the field and the class path.
    """
    if depth > _MAX_CONFIG_DEPTH:
        raise CheckpointError("config nested too deeply", path=path, field=where)
    if isinstance(value, Mapping):
        for key, v in value.items():
            field = f"{where}.{key}"
            if key in ("class_path", "_class_path"):
                if not isinstance(v, str) or v not in CHECKPOINT_CLASS_PATHS:
                    raise CheckpointError(
                        f"class_path {v!r} is not an sga component; checkpoints "
                        "may only name sga's registered classes (SECURITY.md)",
                        path=path,
                        field=field,
                    )
            elif key == "_instantiator":
                if not isinstance(v, str) or v not in CHECKPOINT_INSTANTIATORS:
                    raise CheckpointError(
                        f"instantiator {v!r} is refused (SECURITY.md)",
                        path=path,
                        field=field,
                    )
            else:
                check_class_paths(v, path, field, depth + 1)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            check_class_paths(v, path, f"{where}[{i}]", depth + 1)


def read_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` and check its stored configs.

    Returns:
        The checkpoint dict (:data:`FORMAT_KEY` set to the version it had).

    Raises:
        CheckpointError: missing or unreadable file, not a dict, a newer format,
            or a class path outside the registry.
    """
    p = str(path)
    if not Path(p).exists():
        raise CheckpointError("checkpoint not found", path=p)
    try:
        f = open_regular(p, CHECKPOINT_MAX_BYTES, what="checkpoint")
    except DataError as e:
        raise CheckpointError(e.message, path=p) from None
    try:
        with f:
            ckpt = torch.load(f, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 (torch raises many kinds here)
        raise CheckpointError(
            f"not a loadable checkpoint ({type(e).__name__}: {str(e)[:300]})", path=p
        ) from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(
            f"expected a dict, got {type(ckpt).__name__}", path=p, field="(root)"
        )
    version = ckpt.get(FORMAT_KEY, 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise CheckpointError("not a format version", path=p, field=FORMAT_KEY)
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"written in checkpoint format {version}; this sga reads formats up to "
            f"{FORMAT_VERSION}: upgrade sga to load it",
            path=p,
            field=FORMAT_KEY,
        )
    ckpt[FORMAT_KEY] = version
    for key in CONFIG_KEYS:
        if key in ckpt:
            check_class_paths(ckpt[key], p, key)
    migrate(ckpt, version)
    return ckpt


_LIGHTGLUE3D = {s for s, (_, name) in MODEL_COMPONENTS.items() if name == "LightGlue3D"}


def migrate(ckpt: dict[str, Any], version: int) -> None:
    """Bring the stored configs of a format-`version` checkpoint to this format.

    Format 1 holds the same fields as 2; 2 -> 3 is read by the loaders (the old
    `mnn_threshold`); below 4, every LightGlue3D spec without ``dustbins`` gets
    ``dustbins: complement`` (the default then), so the model is rebuilt as it
    was trained. Edits `ckpt` in place.
    """
    if version >= 4:
        return

    def walk(value: Any) -> None:
        if isinstance(value, dict):
            if value.get("class_path") in _LIGHTGLUE3D:
                args = value.setdefault("init_args", {})
                if isinstance(args, dict):
                    args.setdefault("dustbins", "complement")
            for v in value.values():
                walk(v)
        elif isinstance(value, list | tuple):
            for v in value:
                walk(v)

    for key in CONFIG_KEYS:
        walk(ckpt.get(key))


def model_config(ckpt: Mapping[str, Any], key: str, path: str) -> dict[str, Any]:
    """The plain model config stored under `key` (e.g. ``sga_model_config``).

    Raises:
        CheckpointError: absent or not a mapping.
    """
    cfg = ckpt.get(key)
    if cfg is None:
        raise CheckpointError(
            f"checkpoint carries no {key} (was it written by sga.fit?)",
            path=path,
            field=key,
        )
    if not isinstance(cfg, Mapping):
        raise CheckpointError(
            f"expected a mapping, got {type(cfg).__name__}", path=path, field=key
        )
    return dict(cfg)


def data_section(cfg: Mapping[str, Any], path: str | None, key: str) -> dict:
    """The stored `data` settings, type-checked (feature dims, kNN edges)."""
    data = cfg.get("data") or {}
    if not isinstance(data, Mapping):
        raise CheckpointError("expected a mapping", path=path, field=f"{key}.data")
    kinds = {"vl_dim": int, "text_dim": int, "k": int, "max_dist": float}
    for name, kind in kinds.items():
        v = data.get(name)
        if v is None:
            continue
        ok = not isinstance(v, bool) and (
            isinstance(v, int) if kind is int else isinstance(v, int | float)
        )
        if not ok or v <= 0 or v != v or v == float("inf"):
            raise CheckpointError(
                f"must be a positive {kind.__name__}, got {v!r}",
                path=path,
                field=f"{key}.data.{name}",
            )
    return dict(data)


def build_components(
    cfg: Mapping[str, Any],
    names: tuple[str, ...],
    path: str | None,
    key: str,
    trusted: bool = False,
) -> tuple[dict[str, nn.Module], dict[str, dict[str, Any]]]:
    """Build the named components of a stored model config, links applied.

    Returns:
        The modules and their linked `{class_path, init_args}` specs, by name.

    Raises:
        CheckpointError: a missing component, a class outside the registry, or
            arguments that do not fit the class (naming the field).
    """
    for name in names:
        if name not in cfg:
            raise CheckpointError("missing", path=path, field=f"{key}.{name}")
        if not trusted:
            check_int_args(cfg[name], path, f"{key}.{name}")
        try:
            component_spec(cfg[name], name)
        except ConfigError as e:
            raise CheckpointError(str(e), path=path, field=f"{key}.{name}") from None
    try:
        specs = link_model_config(
            {n: cfg[n] for n in names}, data_section(cfg, path, key)
        )
    except ConfigError as e:
        raise CheckpointError(str(e), path=path, field=key) from None
    out = {}
    for name in names:
        try:
            out[name] = instantiate(specs[name], trusted=trusted)
        except ConfigError as e:
            raise CheckpointError(str(e), path=path, field=f"{key}.{name}") from None
    return out, specs


def state_dict(
    ckpt: Mapping[str, Any], path: str, prefixes: tuple[str, ...] = ("model.",)
) -> dict[str, Tensor]:
    """The tensors under the first of `prefixes` that has any, prefix stripped.

    A bare state dict (tensors at the top level) is accepted as well.

    Raises:
        CheckpointError: no state dict, non-tensor entries, or no key with any
            of the prefixes.
    """
    state = ckpt.get("state_dict", ckpt if _all_tensors(ckpt) else None)
    if state is None:
        raise CheckpointError("missing", path=path, field="state_dict")
    if not isinstance(state, Mapping) or not _all_tensors(state):
        raise CheckpointError(
            "expected a mapping of parameter names to tensors",
            path=path,
            field="state_dict",
        )
    for prefix in prefixes:
        out = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        if out:
            return out
    raise CheckpointError(
        f"no keys start with any of {list(prefixes)}", path=path, field="state_dict"
    )


def _all_tensors(d: Any) -> bool:
    return (
        isinstance(d, Mapping)
        and len(d) > 0
        and all(isinstance(k, str) and isinstance(v, Tensor) for k, v in d.items())
    )


# the integer arguments of a stored model config, bounded before any module is
# built (a hostile config of registered classes could otherwise ask for 10^5
# layers or a width of 2^20): per argument name, else INT_ARG_MAX
INT_ARG_LIMITS = {"layers": 32, "heads": 64, "iters": 1000}
INT_ARG_MAX = 1 << 13  # widths and dims (the paper's widest is 768)


def check_int_args(value: Any, path: str | None, field: str) -> None:
    """Refuse integer arguments beyond :data:`INT_ARG_LIMITS` / :data:`INT_ARG_MAX`
    anywhere in a stored component spec (nested specs included).

    Raises:
        CheckpointError: naming the field of the first one.
    """
    if isinstance(value, Mapping):
        for k, v in value.items():
            where = f"{field}.{k}"
            if isinstance(v, int) and not isinstance(v, bool):
                most = INT_ARG_LIMITS.get(str(k), INT_ARG_MAX)
                if not -most <= v <= most:
                    raise CheckpointError(
                        f"{v} is beyond {most}: not a model sga builds",
                        path=path,
                        field=where,
                    )
            else:
                check_int_args(v, path, where)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            check_int_args(v, path, f"{field}[{i}]")


def check_model_specs(value: Any, path: str | None, field: str) -> None:
    """:func:`check_int_args` on every sga model component spec (a mapping with
    a ``class_path`` of :data:`~sga.config.MODEL_COMPONENTS`) within `value`."""
    if isinstance(value, Mapping):
        if value.get("class_path") in MODEL_COMPONENTS:
            check_int_args(value.get("init_args"), path, f"{field}.init_args")
        for k, v in value.items():
            check_model_specs(v, path, f"{field}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            check_model_specs(v, path, f"{field}[{i}]")


def probe_fit(
    build: Callable[[], nn.Module], state: Mapping[str, Tensor], path: str
) -> None:
    """Build the stored config's model on the ``meta`` device (no memory, no
    initialisation) and check that the weights fit it, before the real build.

    Raises:
        CheckpointError: as :func:`load_weights`, or a config that cannot be
            built (naming the field where the builder does).
    """
    with torch.device("meta"):
        probe = build()
    check_fit(probe, state, path)


def check_fit(module: nn.Module, state: Mapping[str, Tensor], path: str) -> None:
    """The keys and shapes of `state` are exactly `module`'s.

    Raises:
        CheckpointError: missing/unexpected keys or shapes that differ from the
            stored config's model, naming the first few parameters.
    """
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [
        f"{k} {list(state[k].shape)} vs {list(v.shape)} expected"
        for k, v in own.items()
        if k in state and state[k].shape != v.shape
    ]
    problems = []
    for what, keys in (
        ("missing", missing),
        ("unexpected", unexpected),
        ("shape", wrong),
    ):
        if keys:
            more = f" (+{len(keys) - 3} more)" if len(keys) > 3 else ""
            problems.append(f"{what}: {', '.join(keys[:3])}{more}")
    if problems:
        raise CheckpointError(
            "weights do not fit the stored model config — " + "; ".join(problems),
            path=path,
            field="state_dict",
        )


def load_weights(module: nn.Module, state: Mapping[str, Tensor], path: str) -> None:
    """`module.load_state_dict(state)` (strict), mismatches as CheckpointError.

    Raises:
        CheckpointError: as :func:`check_fit`, or weights that do not load.
    """
    check_fit(module, state, path)
    try:
        module.load_state_dict(state)
    except RuntimeError as e:  # e.g. a dtype that cannot be copied
        raise CheckpointError(
            f"weights do not load ({str(e)[:300]})", path=path, field="state_dict"
        ) from None
