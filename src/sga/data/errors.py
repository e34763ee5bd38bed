"""Errors raised for bad input data, and how the commands report them."""

from __future__ import annotations

import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager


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
        self.message = message  # without the file/sample/field prefix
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


class DataWarning(UserWarning):
    """Input that was read, with parts skipped or guessed (said once per file,
    with counts): a dangling edge, a label no label space names."""


def print_notes(prog: str, notes: list[str]) -> None:
    """Print a command's `notes` to stderr as ``{prog}: {note}``, and forget them
    (a later error does not print them again)."""
    for n in notes:
        print(f"{prog}: {n}", file=sys.stderr)
    notes.clear()


@contextmanager
def exit_on_data_error(prog: str, notes: Sequence[str] = ()) -> Iterator[None]:
    """A command's guard: a :class:`DataError` becomes one line on stderr and exit 2.

    Prints `notes` (what the command had to say so far) first, then
    ``{prog}: error: {message}``, and raises ``SystemExit(2)`` without a traceback,
    as argparse does for a bad argument.
    """
    try:
        yield
    except DataError as e:
        print_notes(prog, list(notes))  # `notes` may be any sequence here
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
