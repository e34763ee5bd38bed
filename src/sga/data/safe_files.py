"""Bounded reads of files that anyone may hand over (SECURITY.md).

Every reader of a user or index file opens it through :func:`open_regular`:

- the path must name a regular file: a FIFO would block forever, a device may
  never end, a socket cannot be read; they are refused before a byte is read
  (the file is opened with ``O_NONBLOCK`` and checked with ``fstat``, so a FIFO
  swapped in after a check cannot block either);
- a file read from inside a folder of data (an index, a cache shard, a dataset)
  may be a link only to somewhere inside that folder;
- its size is checked against a cap for its kind before it is read.

:func:`read_npy` parses a ``.npy`` header with :mod:`numpy.lib.format` and checks
the shape it declares against the file's size before any data is touched.
:func:`check_ply` and :func:`check_pcd` do the same for point-cloud headers
before open3d sees the file.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import stat
from pathlib import Path
from typing import BinaryIO

import numpy as np

from sga.data.errors import DataError

# size caps per kind of file (bytes); a real file of the kind is far smaller
JSON_MAX_BYTES = 64 << 20  # topology maps, index / shard metadata (real: <= 3 MB)
DSG_MAX_BYTES = 256 << 20  # Spark-DSG files, meshes included (real: <= 3 MB)
PICKLE_MAX_BYTES = 16 << 30  # released pair pickles (read into memory)
CHECKPOINT_MAX_BYTES = 16 << 30
NPY_MAX_BYTES = 1 << 40  # memory-mapped index and shard arrays: the disk's size
CLOUD_MAX_BYTES = 4 << 30  # .npy / .ply / .pcd point clouds
HEADER_MAX_BYTES = 1 << 16  # a PLY / PCD header
MAX_POINTS = 1 << 31  # points (or rows) a cloud may declare
_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a folder",
}


def _size(n: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n} {unit}" if unit == "bytes" else f"{n:.0f} {unit}"
        n /= 1024
    return f"{n} bytes"


def inside(path: str | os.PathLike, root: str | os.PathLike) -> Path:
    """`path`, after checking that it (links followed) stays inside `root`.

    Raises:
        DataError: naming `path` when a link leads out of `root`.
    """
    path = Path(path)
    real, top = os.path.realpath(path), os.path.realpath(root)
    if real != top and not real.startswith(top.rstrip(os.sep) + os.sep):
        raise DataError(f"a link that leads out of {root} (to {real})", path=path)
    return path


def open_regular(
    path: str | os.PathLike,
    max_bytes: int,
    root: str | os.PathLike | None = None,
    what: str = "file",
) -> BinaryIO:
    """Open a regular file of at most `max_bytes` for reading (binary).

    Args:
        path: the file.
        max_bytes: the cap for its kind (the module's ``*_MAX_BYTES``).
        root: the folder of data it belongs to: links may not leave it.
        what: the kind, for messages ("JSON file", "checkpoint", ...).

    Raises:
        DataError: naming the file, for a missing file, a FIFO, device, socket
            or folder, a link out of `root`, or more bytes than the cap.
        OSError: too many open files (the process's limit, not the file).
    """
    path = Path(path)
    if root is not None:
        inside(path, root)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if e.errno in (errno.EMFILE, errno.ENFILE):
            raise  # not the file's fault: the caller says what is
        raise DataError(f"cannot read ({e.strerror})", path=path) from None
    try:
        st = os.fstat(fd)
        kind = stat.S_IFMT(st.st_mode)
        if kind != stat.S_IFREG:
            raise DataError(
                f"{_KINDS.get(kind, 'not a regular file')}, not a regular {what}",
                path=path,
            )
        if st.st_size > max_bytes:
            raise DataError(
                f"{_size(st.st_size)}, more than a {what} may have "
                f"({_size(max_bytes)})",
                path=path,
            )
        if hasattr(os, "O_NONBLOCK"):  # a regular file: back to blocking reads
            fl = fcntl.fcntl(fd, fcntl.F_GETFL)
            fcntl.fcntl(fd, fcntl.F_SETFL, fl & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(
    path: str | os.PathLike,
    max_bytes: int,
    root: str | os.PathLike | None = None,
    what: str = "file",
) -> bytes:
    """The bytes of a regular file of at most `max_bytes` (:func:`open_regular`);
    a file that grows past the cap while read is refused too."""
    with open_regular(path, max_bytes, root, what) as f:
        size = os.fstat(f.fileno()).st_size  # read() allocates what it is asked
        parts = [f.read(size + 1)]
        n = len(parts[0])
        while n > size and n <= max_bytes:  # growing while read (or /proc)
            parts.append(f.read(1 << 20))
            if not parts[-1]:
                break
            n += len(parts[-1])
        data = b"".join(parts)
    if len(data) > max_bytes:
        raise DataError(f"grew past {_size(max_bytes)} while read", path=path)
    return data


def read_text(
    path: str | os.PathLike,
    max_bytes: int,
    root: str | os.PathLike | None = None,
    what: str = "file",
) -> str:
    """:func:`read_bytes` as UTF-8 text.

    Raises:
        DataError: naming the file: unreadable, too large, not UTF-8.
    """
    try:
        return read_bytes(path, max_bytes, root, what).decode("utf-8")
    except OSError as e:
        raise DataError(f"cannot read ({e})", path=path) from None
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text ({e})", path=path) from None


# ---------------------------------------------------------------------------
# .npy


def read_npy(
    path: str | os.PathLike,
    mmap: bool = False,
    root: str | os.PathLike | None = None,
    max_bytes: int = NPY_MAX_BYTES,
) -> np.ndarray:
    """A ``.npy`` array, its header checked before any data is read.

    The header is parsed with :mod:`numpy.lib.format`; the dtype must be plain
    numeric (bool, integer, float, complex: no objects, bytes, void, structured
    or subarray dtypes), and the bytes the shape
    declares must be exactly the bytes after the header.

    Args:
        path: the file.
        mmap: memory-map it read-only (else read into memory).
        root: the folder of data it belongs to (see :func:`open_regular`).
        max_bytes: the cap for the file.

    Raises:
        DataError: naming the file, for an empty or truncated file, another
            format (an ``.npz`` or a pickle named ``.npy``), an unsupported
            dtype, or a shape the file does not hold.
    """
    fmt = np.lib.format
    with open_regular(path, max_bytes, root, ".npy file") as f:
        size = os.fstat(f.fileno()).st_size
        try:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:
                raise ValueError(f"format version {version}")
        except (ValueError, OSError, EOFError, SyntaxError, TypeError) as e:
            what = "empty" if size == 0 else f"not a .npy array ({str(e)[:200]})"
            raise DataError(what, path=path) from None
        if dtype.kind not in "biufc" or dtype.fields is not None or dtype.subdtype:
            raise DataError(f"dtype {dtype} is not a plain numeric dtype", path=path)
        offset = f.tell()
        if math.prod(int(d) or 1 for d in shape) * dtype.itemsize >= 1 << 62:
            raise DataError(f"shape {list(shape)} is beyond any array", path=path)
        count = math.prod(int(d) for d in shape)
        need = count * dtype.itemsize
        if need != size - offset:
            raise DataError(
                f"the header declares {dtype} {list(shape)} ({_size(need)}), "
                f"the file holds {_size(size - offset)} of data",
                path=path,
            )
        order = "F" if fortran else "C"
        if count == 0:
            return np.zeros(shape, dtype=dtype, order=order)
        if mmap:
            return np.memmap(
                f, dtype=dtype, mode="r", offset=offset, shape=shape, order=order
            )
        buf = bytearray(need)
        if f.readinto(buf) != need:
            raise DataError("shorter than its header says", path=path)
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order=order)


# ---------------------------------------------------------------------------
# point-cloud headers


def _header_lines(path: Path, end: bytes, what: str) -> tuple[list[str], int, int]:
    """The header lines of a PLY / PCD file up to the line starting with `end`,
    the header's length in bytes and the file's size."""
    with open_regular(path, CLOUD_MAX_BYTES, what=what) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(HEADER_MAX_BYTES)
    lines, at = [], 0
    for raw in head.split(b"\n"):
        at += len(raw) + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise DataError(f"a {what} header must be ASCII text", path=path) from None
        lines.append(line)
        if line.split(" ", 1)[0] == end.decode():
            return lines, at, size
        if at >= len(head):
            break
    raise DataError(
        f"no '{end.decode()}' within the first {_size(HEADER_MAX_BYTES)}", path=path
    )


def _count(token: str, path: Path, field: str) -> int:
    if not token.isdigit():
        raise DataError(f"{token!r} is not a count", path=path, field=field)
    n = int(token)
    if n > MAX_POINTS:
        raise DataError(f"{n} is more than {MAX_POINTS}", path=path, field=field)
    return n


_PLY_SIZES = {
    **dict.fromkeys(("char", "uchar", "int8", "uint8"), 1),
    **dict.fromkeys(("short", "ushort", "int16", "uint16"), 2),
    **dict.fromkeys(("int", "uint", "int32", "uint32", "float", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}


def check_ply(path: str | os.PathLike) -> None:
    """Check a PLY header against the file's size before open3d reads it.

    Raises:
        DataError: naming the file and field, for a header that is not PLY, an
            unknown type, or element counts the file cannot hold (binary: the
            fixed bytes of every row; ASCII: at least two bytes per value).
    """
    path = Path(path)
    lines, at, size = _header_lines(path, b"end_header", "PLY file")
    if lines[0] != "ply":
        raise DataError("does not start with 'ply'", path=path)
    fmt, need = None, 0
    element: list = []  # [name, count, fixed bytes, values]
    elements = []
    for line in lines[1:-1]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format" and len(w) == 3:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3:
            element = [w[1], _count(w[2], path, f"element {w[1]}"), 0, 0]
            elements.append(element)
        elif w[0] == "property" and element:
            types = w[2:4] if w[1] == "list" and len(w) == 5 else w[1:2]
            if len(w) < 3 or any(t not in _PLY_SIZES for t in types):
                raise DataError(f"unknown property {line!r}", path=path, field="header")
            element[2] += _PLY_SIZES[types[0]]  # a list: at least its count
            element[3] += 1
        else:
            raise DataError(f"unexpected line {line!r}", path=path, field="header")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DataError(f"unknown format {fmt!r}", path=path, field="format")
    for _, n, fixed, values in elements:
        need += n * (fixed if fmt != "ascii" else 2 * max(values, 1))
    if need > size - at:
        raise DataError(
            f"the header declares {', '.join(f'{n} {e}' for e, n, _, _ in elements)}: "
            f"at least {_size(need)}, the file holds {_size(size - at)}",
            path=path,
            field="element",
        )


def check_pcd(path: str | os.PathLike) -> None:
    """Check a PCD header against the file's size before open3d reads it.

    Raises:
        DataError: naming the file and field, for a header without FIELDS /
            SIZE / COUNT / POINTS / DATA, disagreeing counts, or more points
            than the file can hold (binary: every row's bytes; compressed: the
            declared uncompressed size, at most 256 times the file; ASCII: at
            least two bytes per value).
    """
    path = Path(path)
    lines, at, size = _header_lines(path, b"DATA", "PCD file")
    head = {}
    for line in lines:
        w = line.split()
        if w and not w[0].startswith("#"):
            head[w[0].upper()] = w[1:]
    for key in ("FIELDS", "SIZE", "POINTS", "DATA"):
        if not head.get(key):
            raise DataError("missing", path=path, field=key)
    fields = head["FIELDS"]
    sizes = [_count(s, path, "SIZE") for s in head["SIZE"]]
    counts = [_count(c, path, "COUNT") for c in head.get("COUNT", ["1"] * len(fields))]
    if not (len(fields) == len(sizes) == len(counts)):
        raise DataError(
            "FIELDS, SIZE and COUNT must have one entry per field", path=path
        )
    points = _count(head["POINTS"][0], path, "POINTS")
    if "WIDTH" in head and "HEIGHT" in head:
        w = _count(head["WIDTH"][0], path, "WIDTH")
        h = _count(head["HEIGHT"][0], path, "HEIGHT")
        if w * h != points:
            raise DataError(
                f"WIDTH x HEIGHT = {w * h}, POINTS = {points}",
                path=path,
                field="POINTS",
            )
    row = sum(s * c for s, c in zip(sizes, counts))
    data = head["DATA"][0].lower()
    left = size - at
    if data == "binary":
        need, cap = points * row, left
    elif data == "binary_compressed":
        need, cap = points * row, 256 * left
    elif data == "ascii":
        need, cap = points * 2 * sum(counts), left
    else:
        raise DataError(f"unknown DATA {data!r}", path=path, field="DATA")
    if need > cap:
        raise DataError(
            f"{points} points of {row} bytes ({_size(points * row)}) in a file with "
            f"{_size(left)} of data",
            path=path,
            field="POINTS",
        )
