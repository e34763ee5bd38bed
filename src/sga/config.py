"""Configuration: config names, an explicit registry of sga classes, argument links.

Two kinds of configuration reach sga. The user's own YAML configs are trusted:
LightningCLI/jsonargparse builds them and may import any `class_path` the user
wrote. A checkpoint's stored config is a file from anyone: models are rebuilt from
it only through :data:`MODEL_COMPONENTS` (:func:`instantiate` with
``trusted=False``), and :data:`CHECKPOINT_CLASS_PATHS` lists every class path a
checkpoint may name at all (:mod:`sga.checkpoint` refuses the rest before
anything is imported).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

CONFIG_DIRS = (Path.cwd() / "configs", Path(__file__).resolve().parents[2] / "configs")


def resolve_config(name: str) -> str:
    """A config path as given if it exists, else the same name under `configs/`."""
    if Path(name).exists():
        return name
    for d in CONFIG_DIRS:
        for cand in (d / name, d / f"{name}.yaml"):
            if cand.exists():
                return str(cand)
    return name  # let jsonargparse report the missing file


def resolve_config_args(argv: list[str]) -> list[str]:
    """Apply resolve_config to every `--config X`, `--config=X`, `-c X` of `argv`."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in ("--config", "-c") and i + 1 < len(argv):
            out += [a, resolve_config(argv[i + 1])]
            i += 2
            continue
        if a.startswith("--config="):
            a = "--config=" + resolve_config(a.split("=", 1)[1])
        out.append(a)
        i += 1
    return out


# ---------------------------------------------------------------------------
# the registry

# sga model components a checkpoint may rebuild: accepted class path -> (module,
# class) of the definition. Both the public spelling (`sga.models.X`, what configs
# write) and the defining module's are accepted.
_COMPONENTS = {
    "sga.models.encoders": ("DGSAEncoder", "FFNEncoder", "TGNNEncoder"),
    "sga.models.matchers": ("CosineMatcher", "LightGlue3D", "OptimalTransportMatcher"),
    "sga.models.scene_embedding": ("SceneEmbedding",),
}
MODEL_COMPONENTS: dict[str, tuple[str, str]] = {
    spelling: (module, name)
    for module, names in _COMPONENTS.items()
    for name in names
    for spelling in (f"sga.models.{name}", f"{module}.{name}")
}

_TRAINING = {
    "sga.losses.matching": ("AssignmentNLLLoss", "InfoNCELoss"),
    "sga.losses.triplet": ("TripletLoss",),
    "sga.lit.alignment": ("AlignmentModule",),
    "sga.lit.retrieval": ("RetrievalModule",),
}
_TORCH_OPTIMIZERS = ("Adam", "AdamW", "SGD", "RMSprop", "Adagrad", "Adamax", "NAdam")
_TORCH_SCHEDULERS = (
    "StepLR",
    "MultiStepLR",
    "ExponentialLR",
    "CosineAnnealingLR",
    "CosineAnnealingWarmRestarts",
    "LinearLR",
    "ConstantLR",
    "OneCycleLR",
    "PolynomialLR",
    "ReduceLROnPlateau",
)
# every class path a checkpoint's stored configs (sga_*_config, hyper_parameters)
# may name; none of them is imported by the check
CHECKPOINT_CLASS_PATHS: frozenset[str] = frozenset(
    [
        *MODEL_COMPONENTS,
        *(
            spelling
            for module, names in _TRAINING.items()
            for name in names
            for spelling in (f"{module.rsplit('.', 1)[0]}.{name}", f"{module}.{name}")
        ),
        *(f"torch.optim.{n}" for n in _TORCH_OPTIMIZERS),
        *(f"torch.optim.lr_scheduler.{n}" for n in _TORCH_SCHEDULERS),
    ]
)
# the one `_instantiator` value Lightning writes for LightningCLI-built modules
CHECKPOINT_INSTANTIATORS: frozenset[str] = frozenset(
    ["lightning.pytorch.cli.instantiate_module"]
)


class ConfigError(ValueError):
    """A config names a class outside the registry or does not fit the class."""


def registered_class(class_path: str) -> type:
    """The sga class registered under `class_path` (:data:`MODEL_COMPONENTS`)."""
    try:
        module, name = MODEL_COMPONENTS[class_path]
    except (KeyError, TypeError):
        msg = f"class_path {class_path!r} is not an sga model component"
        raise ConfigError(msg) from None
    return getattr(importlib.import_module(module), name)


def _import(class_path: str) -> Any:
    module, _, name = class_path.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as e:
        raise ConfigError(f"cannot import class_path {class_path!r} ({e})") from None


def instantiate(config: Mapping[str, Any], trusted: bool = False) -> Any:
    """Build an object from a `{"class_path": ..., "init_args": {...}}` mapping.

    Nested mappings with a `class_path` are built first, as jsonargparse does.

    Args:
        config: the class path and its keyword arguments.
        trusted: the user's own config: any importable class path is built.
            Otherwise (a checkpoint's config) only :data:`MODEL_COMPONENTS`.

    Raises:
        ConfigError: a class path outside the registry (untrusted), arguments that
            do not fit the class, or a malformed mapping.
    """

    def build(v: Any) -> Any:
        if isinstance(v, Mapping) and "class_path" in v:
            return instantiate(v, trusted)
        if isinstance(v, Mapping):
            return {k: build(x) for k, x in v.items()}
        if isinstance(v, list):
            return [build(x) for x in v]
        return v

    if not isinstance(config, Mapping) or not isinstance(config.get("class_path"), str):
        raise ConfigError("expected a mapping with a string class_path")
    path = config["class_path"]
    if path in MODEL_COMPONENTS:
        cls = registered_class(path)
    elif trusted:
        cls = _import(path)
    else:
        raise ConfigError(f"class_path {path!r} is not an sga model component")
    init = config.get("init_args") or {}
    if not isinstance(init, Mapping) or not all(isinstance(k, str) for k in init):
        raise ConfigError(f"{path}: init_args must be a mapping of names")
    try:
        return cls(**{k: build(v) for k, v in init.items()})
    except (TypeError, ValueError, KeyError, AttributeError) as e:
        raise ConfigError(f"{path}: arguments do not fit ({e})") from None


# ---------------------------------------------------------------------------
# argument links shared by sga.fit and the checkpoint loaders

# (source, target) of LightningCLI's `link_arguments`, relative to the config
# root; the linked value is not stored in the model's hyper-parameters, so the
# loaders re-apply the same links (:func:`link_model_config`)
ARGUMENT_LINKS: tuple[tuple[str, str], ...] = (
    ("data.vl_dim", "model.init_args.encoder.init_args.vl_dim"),
    ("data.text_dim", "model.init_args.encoder.init_args.text_dim"),
    (
        "model.init_args.encoder.init_args.out_dim",
        "model.init_args.matcher.init_args.dim",
    ),
    (
        "model.init_args.encoder.init_args.out_dim",
        "model.init_args.embedding.init_args.dim",
    ),
)


def component_spec(spec: Any, field: str) -> dict[str, Any]:
    """A copy `{"class_path": str, "init_args": dict}` of one component's config.

    Raises:
        ConfigError: naming `field` when `spec` is not such a mapping.
    """
    if not isinstance(spec, Mapping) or not isinstance(spec.get("class_path"), str):
        raise ConfigError(f"{field}: expected a mapping with a string class_path")
    init = spec.get("init_args") or {}
    if not isinstance(init, Mapping):
        raise ConfigError(f"{field}.init_args: expected a mapping")
    return {"class_path": spec["class_path"], "init_args": dict(init)}


def link_model_config(
    components: Mapping[str, Any], data: Mapping[str, Any] | None = None
) -> dict[str, dict[str, Any]]:
    """The components of a model section (`encoder`, `matcher`, `embedding`, ...)
    with :data:`ARGUMENT_LINKS` applied from `data` and between components.

    Args:
        components: `{"encoder": {class_path, init_args}, ...}`; only the names
            present are returned.
        data: the data section (`vl_dim`, `text_dim`, ...).

    Raises:
        ConfigError: a component that is not a class_path mapping.
    """
    out = {k: component_spec(v, k) for k, v in components.items()}
    root = {"data": dict(data or {}), "model": {"init_args": out}}

    def lookup(dotted: str) -> tuple[bool, Any]:
        node: Any = root
        for part in dotted.split("."):
            if not isinstance(node, Mapping) or part not in node:
                return False, None
            node = node[part]
        return True, node

    for src, dst in ARGUMENT_LINKS:
        found, value = lookup(src)
        parent, _, leaf = dst.rpartition(".")
        ok, target = lookup(parent)
        if found and ok and isinstance(target, dict):
            target[leaf] = value  # as LightningCLI: the source wins
    return out
