"""Errors raised for bad input data."""

from __future__ import annotations


class DataError(ValueError):
    """Malformed or unsafe input data.

    The message always names the offending file (when there is one), the sample
    (when the file holds several) and the field, so a user can find and fix it.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | None = None,
        sample: int | str | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.sample = sample
        self.field = field
        where = []
        if path is not None:
            where.append(f"file {self.path}")
        if sample is not None:
            where.append(f"sample {sample}")
        if field is not None:
            where.append(f"field '{field}'")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
