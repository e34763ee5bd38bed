"""How a command reads scene-graph files: the options that name a mapper's labels
(label spaces), choose its layers and a ``.house``'s vocabulary, shared by every
command that reads graphs (``sga.align``, ``sga.relocalize``), and the reading
itself, with the reader's warnings turned into the command's notes.
"""

from __future__ import annotations

import argparse
import warnings
from typing import Any

from sga.data.io.labelspace import DEFAULT_LAYERS, LAYERS, VOCABULARIES, layer_ids


def _layers(text: str) -> tuple[str, ...]:
    layers = tuple(x.strip() for x in text.split(",") if x.strip())
    try:
        layer_ids(layers)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return layers


def add_reading_options(p: argparse.ArgumentParser, sides: str = "ab") -> None:
    """Add ``--labelspace`` (and ``--labelspace-<side>`` per side), ``--layers``
    and ``--vocabulary`` to a command's parser."""
    g = p.add_argument_group("robot scene graphs (Spark-DSG / Hydra, .house)")
    g.add_argument(
        "--labelspace",
        help="names of the integer semantic labels: Hydra's YAML (label_names), "
        "JSON {id: name} or CSV id,name; before the file's own",
    )
    for side in sides:
        g.add_argument(f"--labelspace-{side}", help=f"label space of graph {side} only")
    g.add_argument(
        "--layers",
        type=_layers,
        default=DEFAULT_LAYERS,
        help=f"Spark-DSG layers read as nodes, comma-separated: {', '.join(LAYERS)}"
        f" (default: {','.join(DEFAULT_LAYERS)})",
    )
    g.add_argument(
        "--vocabulary",
        choices=VOCABULARIES,
        default=VOCABULARIES[0],
        help=".house object names: mpcat40 classes or the annotators' raw categories",
    )


def label_space(args: argparse.Namespace, side: str | None = None) -> Any:
    """The label space the options give graph `side` (None: the shared one)."""
    from sga.data.io.labelspace import read_labelspace

    own = getattr(args, f"labelspace_{side}", None) if side else None
    path = own or args.labelspace
    return read_labelspace(path) if path else None


def read_graph(
    path: str,
    args: argparse.Namespace,
    side: str | None,
    notes: list[str],
    labels: Any | None = None,
) -> Any:
    """Read one graph file as the options say; its reader's
    :class:`~sga.data.errors.DataWarning` become `notes`. `labels`: the label
    space :func:`label_space` gives, already read (a command reading many
    files parses it once).

    Raises:
        DataError: naming the file (and field) when it cannot be read.
    """
    from sga.data.errors import DataWarning
    from sga.data.io.scene_graphs import read_scene_graph

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataWarning)
        if labels is None:
            labels = label_space(args, side)
        g = read_scene_graph(path, labels, args.layers, args.vocabulary)
    for w in caught:
        if issubclass(w.category, DataWarning):
            notes.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    g.meta.setdefault("source", str(path))
    return g
