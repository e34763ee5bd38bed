"""The compact layout of a dataset: ``shards/index.json`` names its shards by
split (what the synthetic generator writes), read strictly.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sga.data.cache.arrays import CACHE_VERSION
from sga.data.cache.shard import Shard
from sga.data.durable import (
    atomic_write,
)
from sga.data.errors import DataError
from sga.data.io import (
    SPLITS,
    read_json,
)
from sga.data.safe_files import inside

COMPACT_INDEX = "shards/index.json"  # under a dataset root: its shards, by split


COMPACT_FORMAT = "sga-shards"


SHARD_KINDS = {
    ("f2s", "self"),
    ("f2s", "cross"),
    ("f2s", "open_vocab"),
    ("s2s", "subscan"),
}


def is_compact(root: str | os.PathLike) -> bool:
    """Whether the dataset root `root` stores its pairs as shards."""
    return (Path(root) / COMPACT_INDEX).is_file()


def write_compact_index(
    root: Path, params: dict, shards: Sequence[tuple[str, str, str, str]]
) -> None:
    """Write :data:`COMPACT_INDEX`: `params` (scale, k, max_dist) and the shards
    as (split, folder name, task, group), in order."""
    by_split: dict[str, list[list[str]]] = {s: [] for s in SPLITS}
    for split, name, task, group in shards:
        by_split[split].append([name, task, group])
    doc = {"format": COMPACT_FORMAT, "version": CACHE_VERSION, "params": params}
    with atomic_write(root / COMPACT_INDEX, "w") as f:
        json.dump({**doc, "shards": by_split}, f, indent=1)


def read_compact_index(
    root: str | os.PathLike,
) -> tuple[dict, dict[str, list[tuple[Path, str, str]]]]:
    """The params and the shards (folder, task, group) by split of a dataset
    stored as shards.

    Raises:
        DataError: naming the file and field for another format or version, bad
            params, a shard name that is not a plain folder name of
            `shards/<split>/`, or an unknown task/group.
    """
    path = Path(root) / COMPACT_INDEX
    doc = read_json(path, root=root)
    if not isinstance(doc, dict) or doc.get("format") != COMPACT_FORMAT:
        raise DataError(f"not an {COMPACT_FORMAT} index", path=path, field="format")
    version = doc.get("version")
    if type(version) is not int or version != CACHE_VERSION:
        raise DataError(
            f"shard version {version!r}; this sga reads "
            f"{CACHE_VERSION}: regenerate the dataset",
            path=path,
            field="version",
        )
    params = doc.get("params")
    ok = (
        isinstance(params, dict)
        and _positive(params.get("scale"))
        and isinstance(params.get("k"), int)
        and not isinstance(params.get("k"), bool)
        and params["k"] >= 0
        and (params.get("max_dist") is None or _positive(params.get("max_dist")))
    )
    if not ok:
        raise DataError(
            "needs scale > 0, an integer k >= 0 and max_dist > 0 or null",
            path=path,
            field="params",
        )
    shards = doc.get("shards")
    if not isinstance(shards, dict) or not set(shards) <= set(SPLITS):
        raise DataError(f"must map splits {SPLITS} to lists", path=path, field="shards")
    out: dict[str, list[tuple[Path, str, str]]] = {s: [] for s in SPLITS}
    seen: dict[Path, str] = {}
    for split, rows in shards.items():
        if not isinstance(rows, list):
            raise DataError("must be a list", path=path, field=f"shards.{split}")
        for j, row in enumerate(rows):
            field = f"shards.{split}[{j}]"
            if (
                not isinstance(row, list)
                or len(row) != 3
                or not all(isinstance(v, str) for v in row)
            ):
                raise DataError("must be [name, task, group]", path=path, field=field)
            name, task, group = row
            if (
                name in ("", ".", "..")
                or Path(name).name != name
                or "\\" in name
                or "\x00" in name
            ):
                raise DataError(
                    f"{name!r} is not a folder name", path=path, field=field
                )
            if (task, group) not in SHARD_KINDS:
                raise DataError(
                    f"unknown task/group {task}/{group}", path=path, field=field
                )
            d = path.parent / split / name
            inside(d, root)  # a shard folder may not link out of the dataset
            where = seen.setdefault(_resolved(d, path, field), field)
            if where != field:  # a shard counted twice, or shared between splits
                raise DataError(f"the same shard as {where}", path=path, field=field)
            _agrees(d, task, group, params, path, field)
            out[split].append((d, task, group))
    return params, out


def _resolved(d: Path, index: Path, field: str) -> Path:
    try:
        return d.resolve(strict=True)
    except (OSError, RuntimeError) as e:
        msg = f"no shard folder {d.name!r} ({type(e).__name__})"
        raise DataError(msg, path=index, field=field) from None


def _agrees(
    d: Path, task: str, group: str, params: dict, index: Path, field: str
) -> None:
    """The shard's own info.json says what the index says of it."""
    info = Shard._info(d / "info.json")
    for key, want in (
        ("task", task),
        ("group", group),
        ("k", params["k"]),
        ("max_dist", params["max_dist"]),
    ):
        if info.get(key) != want:
            raise DataError(
                f"{key} {info.get(key)!r} but the index says {want!r}",
                path=d / "info.json",
                field=key,
            )


def _positive(v: object) -> bool:
    return (
        isinstance(v, (int, float))
        and not isinstance(v, bool)
        and bool(np.isfinite(v))
        and v > 0
    )
