"""JSON in and out, strictly: bounded reads, no NaN tokens, atomic writes, and the
field checks every JSON format of sga uses (naming the file and field).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.safe_files import JSON_MAX_BYTES, read_text


def json_safe(x: Any) -> Any:
    """NaN/inf -> None, numpy scalars and arrays -> Python, recursively."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_json(path: str | os.PathLike, doc: Any, indent: int = 1) -> Any:
    """Write `doc` atomically as strict JSON (:func:`json_safe`: no NaN tokens);
    returns the document as written."""
    doc = json_safe(doc)
    with atomic_write(path, "w") as f:
        json.dump(doc, f, indent=indent, allow_nan=False)
    return doc


def _req(d: Any, key: str, path: Path, sample: str | None = None) -> Any:
    d = _obj(d, path, key, sample)
    if key not in d:
        raise DataError("missing", path=path, sample=sample, field=key)
    return d[key]


def _kind(x: Any) -> str:
    """The JSON name of a parsed value's type (for messages)."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean"}
    names.update({int: "a number", float: "a number", type(None): "null"})
    return names.get(type(x), type(x).__name__)


def _is_number(v: Any) -> bool:
    """A JSON number (int or float, not a boolean)."""
    return type(v) is float or type(v) is int


def _of_type(
    x: Any, kind: type, what: str, path: Path, field: str, sample: str | None
) -> Any:
    """`x` if it is a `kind`, else a DataError saying what was expected."""
    if not isinstance(x, kind):
        raise DataError(
            f"expected {what}, got {_kind(x)}", path=path, sample=sample, field=field
        )
    return x


def _obj(x: Any, path: Path, field: str, sample: str | None = None) -> dict:
    return _of_type(x, dict, "a JSON object", path, field, sample)


def _vec(x: Any, n: int | None, path: Path, sample: str, field: str) -> np.ndarray:
    """A finite float64 vector from a JSON list of numbers (strict: no strings,
    booleans or nulls; numbers within float range)."""
    _of_type(x, list, "a list of numbers", path, field, sample)
    for v in x:
        if not _is_number(v):
            raise DataError(
                f"{_kind(v)} where a number belongs ({str(v)[:40]!r})",
                path=path,
                sample=sample,
                field=field,
            )
    try:
        a = np.array(x, dtype=np.float64)
    except OverflowError:
        raise DataError(
            "a number outside the float range", path=path, sample=sample, field=field
        ) from None
    if n is not None and a.shape[0] != n:
        raise DataError(
            f"{a.shape[0]} numbers, expected {n}",
            path=path,
            sample=sample,
            field=field,
        )
    if not np.isfinite(a).all():
        raise DataError("contains NaN or Inf", path=path, sample=sample, field=field)
    return a


def _str(x: Any, path: Path, sample: str, field: str) -> str:
    if isinstance(x, bool) or not isinstance(x, str | int):
        raise DataError(
            f"expected a string, got {_kind(x)}", path=path, sample=sample, field=field
        )
    return str(x)


def parse_json(text: str, path: str | os.PathLike | None = None) -> Any:
    """Parse JSON text strictly (:func:`read_json`'s rules); `path` names where it
    came from in the errors (a file, or ``stdin line 3``).

    Raises:
        DataError: duplicate keys, NaN/Infinity tokens, bad JSON, nesting too deep.
    """

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            if k in out:
                raise DataError(f"duplicate key '{k}'", path=path, field=k)
            out[k] = v
        return out

    def constant(name: str) -> Any:
        raise DataError(f"{name} is not a JSON number", path=path)

    try:
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except json.JSONDecodeError as e:
        raise DataError(f"not valid JSON ({e})", path=path) from None
    except RecursionError:
        raise DataError("JSON nested too deeply", path=path) from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        if isinstance(e, DataError):
            raise
        raise DataError(f"not valid JSON ({str(e)[:200]})", path=path) from None


def read_json(
    path: str | os.PathLike,
    root: str | os.PathLike | None = None,
    max_bytes: int = JSON_MAX_BYTES,
) -> Any:
    """Parse a JSON file strictly: duplicate keys, NaN/Infinity tokens, bad UTF-8
    and pathological nesting are a :class:`DataError` naming the file.

    The file is read by :func:`~sga.data.safe_files.read_bytes`: a regular file
    of at most `max_bytes`, inside the folder `root` when given (links may not
    leave it)."""
    path = Path(path)
    return parse_json(read_text(path, max_bytes, root, "JSON file"), path)
