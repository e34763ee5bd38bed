"""An exact unpickler for plain data: containers, numbers, strings, numeric arrays.

Datasets come from anyone (SECURITY.md), so a pickle is read as untrusted input:

- **Exact globals.** ``find_class`` admits the names of :data:`ALLOWED_GLOBALS`
  only (numpy 1.x ``numpy.core`` and numpy 2.x ``numpy._core`` spellings), and
  returns sga's own checked stand-ins, never the real numpy callables: nothing a
  pickle names is imported, and ``numpy.ndarray`` itself cannot be called.
- **Plain dtypes.** A dtype is rebuilt from an allow-listed spelling (bool,
  integers, floats, complex, fixed-size bytes/unicode) and a state without
  fields, sub-arrays or metadata; object, void and structured dtypes are refused
  before any array is built.
- **Checked sizes.** Every declared length is checked against the bytes left in
  the file before the C unpickler allocates it, an array's declared shape against
  its data and against :data:`MAX_ARRAY_ELEMENTS`, the bytes of all arrays against
  the file's size (memo references cannot multiply them), and the loaded object
  against :data:`MAX_DEPTH` and :data:`MAX_ITEMS` (counted as a tree, so a
  memo-amplified structure is refused instead of exploding downstream).
- **One error type.** Any failure while loading, ``MemoryError``,
  ``OverflowError`` and ``RecursionError`` included, becomes
  :class:`~sga.data.errors.DataError` naming the file.
"""

from __future__ import annotations

import collections
import math
import os
import pickle
import pickletools
import re
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_files import PICKLE_MAX_BYTES, read_bytes

MAX_DEPTH = 64  # containers nested deeper than this are refused
MAX_ITEMS = 20_000_000  # container entries + scalars, counted as a tree
MAX_ARRAY_ELEMENTS = 2**31  # elements of one array
MAX_STRING_ITEMSIZE = 1 << 20  # bytes per element of a 'U'/'S' dtype
MAX_INT_BITS = 64  # Python ints wider than this are refused
ARRAY_BYTES_SLACK = 1 << 20  # arrays may hold file size + this many bytes

# the dtype spellings numpy writes for plain numeric and fixed-size string arrays
_DTYPE_SPEC = re.compile(r"^(b1|[iu][1248]|f[248]|c(8|16|32)|f16|[US]\d{0,7})$")
_BYTE_ORDERS = ("<", ">", "|", "=")


class _NdarrayClass:
    """Stand-in for ``numpy.ndarray`` as a pickle names it (not callable)."""

    def __repr__(self) -> str:
        return "<numpy.ndarray (checked stand-in)>"


_NDARRAY = _NdarrayClass()


class _DTypeStub:
    """A dtype under construction: REDUCE gives the spelling, BUILD the state."""

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.value: np.dtype | None = None

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (8, 9):
            raise pickle.UnpicklingError(f"dtype {self.spec}: unexpected state")
        version, order, subarray, names, fields, elsize, _align, flags = state[:8]
        if version not in (3, 4) or order not in _BYTE_ORDERS:
            raise pickle.UnpicklingError(f"dtype {self.spec}: unexpected state")
        if subarray is not None or names is not None or fields is not None:
            raise pickle.UnpicklingError(
                f"dtype {self.spec}: structured dtypes are refused"
            )
        if len(state) == 9 and state[8] is not None:
            raise pickle.UnpicklingError(f"dtype {self.spec}: metadata is refused")
        if not isinstance(flags, int) or flags not in (0, 8):
            raise pickle.UnpicklingError(f"dtype {self.spec}: object-like flags")
        kind, digits = self.spec[0], self.spec[1:]
        if kind in "US":
            unit = 4 if kind == "U" else 1
            size = elsize if isinstance(elsize, int) and elsize > 0 else 0
            size = size or int(digits or 0) * unit
            if size % unit or size > MAX_STRING_ITEMSIZE:
                raise pickle.UnpicklingError(f"dtype {self.spec}: bad item size")
            dt = np.dtype(f"{kind}{size // unit}")
        else:
            dt = np.dtype(self.spec)
            if elsize not in (-1, dt.itemsize):
                raise pickle.UnpicklingError(f"dtype {self.spec}: bad item size")
        if order in "<>" and dt.itemsize > 1:
            dt = dt.newbyteorder(order)
        self.value = dt


class _ArrayStub:
    """An array under construction: BUILD checks the state and makes the array."""

    def __init__(self, loader: _Loader) -> None:
        self._loader = loader
        self.value: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise pickle.UnpicklingError("ndarray: unexpected state")
        if len(state) == 5:
            if state[0] != 1:
                raise pickle.UnpicklingError("ndarray: unknown state version")
            state = state[1:]
        shape, dtype, fortran, data = state
        if not isinstance(fortran, bool):
            raise pickle.UnpicklingError("ndarray: unexpected state")
        self.value = self._loader.array(data, dtype, shape, "F" if fortran else "C")


class _Loader(pickle.Unpickler):
    """The unpickler of :func:`load_plain_pickle` (one per file)."""

    def __init__(self, raw: bytes) -> None:
        self._raw = raw
        self._pos = 0
        self._budget = len(raw) + ARRAY_BYTES_SLACK
        super().__init__(self)  # read/readline below serve the C unpickler

    # -- input: every declared length is checked before anything is allocated --
    def read(self, n: int = -1) -> bytes:
        left = len(self._raw) - self._pos
        if n is None or n < 0:
            n = left
        if n > left:
            raise pickle.UnpicklingError(
                f"a declared length of {n} bytes exceeds the {left} bytes left"
            )
        out = self._raw[self._pos : self._pos + n]
        self._pos += n
        return out

    def readline(self) -> bytes:
        end = self._raw.find(b"\n", self._pos)
        end = len(self._raw) if end < 0 else end + 1
        out = self._raw[self._pos : end]
        self._pos = end
        return out

    # -- globals: exact names, checked stand-ins --------------------------------
    def find_class(self, module: str, name: str) -> Any:
        key = ALLOWED_GLOBALS.get((module, name))
        if key is None:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
        if key == "ndarray":
            return _NDARRAY
        return getattr(self, f"_g_{key}")

    def _g_reconstruct(self, cls: Any, shape: Any, typecode: Any) -> _ArrayStub:
        if cls is not _NDARRAY or not isinstance(typecode, bytes):
            raise pickle.UnpicklingError("_reconstruct: only plain ndarrays")
        return _ArrayStub(self)

    def _g_dtype(self, spec: Any, align: Any = False, copy: Any = True) -> _DTypeStub:
        if not isinstance(spec, str) or not _DTYPE_SPEC.match(spec):
            raise pickle.UnpicklingError(f"dtype {spec!r} is not a plain dtype")
        if align not in (0, 1) or copy not in (0, 1):  # bools, or 0/1 (old numpy)
            raise pickle.UnpicklingError(f"dtype {spec}: unexpected arguments")
        return _DTypeStub(spec)

    def _g_scalar(self, dtype: Any, data: Any = None) -> Any:
        dt = _dtype_of(dtype)
        if not isinstance(data, bytes) or len(data) != dt.itemsize:
            raise pickle.UnpicklingError(f"scalar of {dt}: data does not fit")
        return np.frombuffer(data, dtype=dt)[0].copy()

    def _g_frombuffer(self, buf: Any, dtype: Any, shape: Any, order: Any) -> Any:
        if order not in ("C", "F"):
            raise pickle.UnpicklingError("_frombuffer: unexpected order")
        return self.array(buf, dtype, shape, order)

    def _g_encode(self, text: Any, encoding: Any = "utf-8") -> bytes:
        if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
            raise pickle.UnpicklingError("_codecs.encode: only latin-1 text")
        return text.encode("latin-1")

    def _g_bytearray(self, *args: Any) -> bytearray:
        if not args:
            return bytearray()
        if len(args) == 1 and isinstance(args[0], bytes):
            return bytearray(args[0])
        if len(args) == 2 and isinstance(args[0], str) and args[1] == "latin-1":
            return bytearray(args[0].encode("latin-1"))
        raise pickle.UnpicklingError("bytearray: only from bytes")

    def _g_bytes(self, *args: Any) -> bytes:
        if args:  # protocols 0-2 write b"" as bytes() and the rest via _codecs
            raise pickle.UnpicklingError("bytes: only the empty bytes()")
        return b""

    def _g_set(self, items: Any = ()) -> set:
        return set(_sequence(items, "set"))

    def _g_frozenset(self, items: Any = ()) -> frozenset:
        return frozenset(_sequence(items, "frozenset"))

    def _g_complex(self, real: Any = 0.0, imag: Any = 0.0) -> complex:
        for x in (real, imag):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise pickle.UnpicklingError("complex: only from two numbers")
        return complex(real, imag)

    def _g_ordereddict(self, items: Any = ()) -> collections.OrderedDict:
        return collections.OrderedDict(_sequence(items, "OrderedDict"))

    # -- arrays ---------------------------------------------------------------
    def array(self, data: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
        """A checked copy of `data` as an array of `dtype` and `shape`."""
        dt = _dtype_of(dtype)
        if (
            not isinstance(shape, tuple)
            or len(shape) > 32
            or any(
                isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in shape
            )
        ):
            raise pickle.UnpicklingError(f"ndarray: bad shape {shape!r}"[:200])
        count = math.prod(shape)
        if count > MAX_ARRAY_ELEMENTS:
            raise pickle.UnpicklingError(
                f"ndarray: {count} elements exceed the limit {MAX_ARRAY_ELEMENTS}"
            )
        if isinstance(data, pickle.PickleBuffer | bytearray):
            data = bytes(data)  # a copy: no buffer of the unpickler's stays exported
        if not isinstance(data, bytes):
            raise pickle.UnpicklingError("ndarray: data must be bytes")
        if len(data) != count * dt.itemsize:
            raise pickle.UnpicklingError(
                f"ndarray: shape {list(shape)} of {dt} needs {count * dt.itemsize} "
                f"bytes, the file gives {len(data)}"
            )
        self._budget -= len(data)
        if self._budget < 0:
            raise pickle.UnpicklingError("arrays hold more bytes than the file")
        flat = np.frombuffer(data, dtype=dt, count=count)
        return flat.reshape(shape, order=order).copy(order="K")


def _dtype_of(dtype: Any) -> np.dtype:
    if not isinstance(dtype, _DTypeStub) or dtype.value is None:
        raise pickle.UnpicklingError("expected a plain dtype")
    return dtype.value


def _sequence(items: Any, what: str) -> list | tuple:
    if not isinstance(items, list | tuple):
        raise pickle.UnpicklingError(f"{what}: only from a list or tuple")
    return items


# (module, name) -> the _Loader method that stands in for it (``_g_<value>``)
ALLOWED_GLOBALS: dict[tuple[str, str], str] = {
    ("numpy", "ndarray"): "ndarray",
    ("numpy", "dtype"): "dtype",
    ("numpy.core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy._core.multiarray", "_reconstruct"): "reconstruct",
    ("numpy.core.multiarray", "scalar"): "scalar",
    ("numpy._core.multiarray", "scalar"): "scalar",
    ("numpy.core.numeric", "_frombuffer"): "frombuffer",
    ("numpy._core.numeric", "_frombuffer"): "frombuffer",
    ("_codecs", "encode"): "encode",  # protocol 2 stores bytes as latin-1 text
    **{
        (module, name): name
        for module in ("builtins", "__builtin__")  # protocols 0-2 write __builtin__
        for name in ("bytes", "bytearray", "set", "frozenset", "complex")
    },
    ("collections", "OrderedDict"): "ordereddict",
}

_SCALARS = (str, bytes, bytearray, float, complex, np.generic, type(None))


class _Resolver:
    """Replaces stand-ins by their values and bounds depth and size.

    Shared references stay shared (each object is resolved once), while the size
    is counted as the tree that downstream code walks: a memo-amplified pickle of
    a few hundred bytes that describes 2^40 entries is refused at once.
    """

    def __init__(self, max_depth: int, max_items: int) -> None:
        self.max_depth, self.max_items = max_depth, max_items
        self._done: dict[int, tuple[Any, int]] = {}  # id -> (value, tree size)

    def __call__(self, x: Any) -> Any:
        value, size = self._resolve(x, 0)
        return value

    def _resolve(self, x: Any, depth: int) -> tuple[Any, int]:
        if isinstance(x, bool) or isinstance(x, _SCALARS):
            return x, 1
        if isinstance(x, int):
            if x.bit_length() > MAX_INT_BITS:
                raise DataError(f"an integer of {x.bit_length()} bits")
            return x, 1
        if isinstance(x, _ArrayStub | _DTypeStub):
            if x.value is None:
                raise DataError("an array or dtype without its state")
            return x.value, 1
        if isinstance(x, np.ndarray):  # made by _frombuffer
            return x, 1
        done = self._done.get(id(x))
        if done is not None:
            return done
        if depth >= self.max_depth:
            raise DataError(f"nested deeper than {self.max_depth} levels")
        size = 1
        if isinstance(x, list | tuple | set | frozenset):
            parts = []
            for v in x:
                value, n = self._resolve(v, depth + 1)
                if isinstance(x, set | frozenset) and not _hashable(value):
                    raise DataError("an array inside a set")
                parts.append(value)
                size = self._grow(size, n)
            out: Any = type(x)(parts) if not isinstance(x, list) else parts
        elif isinstance(x, dict):  # OrderedDict included
            out = collections.OrderedDict() if type(x) is not dict else {}
            for k, v in x.items():
                key, n0 = self._resolve(k, depth + 1)
                if not _hashable(key):
                    raise DataError("an array used as a key")
                value, n1 = self._resolve(v, depth + 1)
                out[key] = value
                size = self._grow(size, n0 + n1)
        else:
            raise DataError(f"unexpected object of type {type(x).__name__}")
        self._done[id(x)] = (out, size)
        return out, size

    def _grow(self, size: int, n: int) -> int:
        size += n
        if size > self.max_items:
            raise DataError(f"more than {self.max_items} items (amplified structure?)")
        return size


def _hashable(x: Any) -> bool:
    return not isinstance(x, np.ndarray | list | dict | set)


def _check_lengths(raw: bytes) -> None:
    """Walk the opcodes once: every declared length must fit in the file.

    The C unpickler allocates a counted ``bytes``/``bytearray`` before reading
    it, so a header declaring 2^62 bytes must be refused before it runs.
    """
    try:
        for _op, _arg, _pos in pickletools.genops(raw):
            pass
    except ValueError as e:  # genops' "expected N bytes, but only M remain", ...
        raise pickle.UnpicklingError(str(e)[:200]) from None


def load_plain_pickle(
    path: str | os.PathLike,
    max_depth: int = MAX_DEPTH,
    max_items: int = MAX_ITEMS,
) -> Any:
    """Load a pickle that may hold only plain data (no code execution).

    Args:
        path: the pickle file.
        max_depth: deepest container nesting admitted.
        max_items: most container entries and scalars, counted as a tree.

    Raises:
        DataError: naming the file, if it references anything but numeric arrays,
            plain dtypes and Python containers/scalars, declares sizes its bytes
            do not hold, exceeds a bound, or cannot be read.
    """
    path = Path(path)
    try:
        raw = read_bytes(path, PICKLE_MAX_BYTES, what="pickle")
    except OSError as e:
        raise DataError(f"cannot read ({e})", path=path) from None
    return loads_plain(raw, path, max_depth, max_items)


def loads_plain(
    raw: bytes,
    path: str | os.PathLike | None = None,
    max_depth: int = MAX_DEPTH,
    max_items: int = MAX_ITEMS,
) -> Any:
    """:func:`load_plain_pickle` of bytes already read (`path` names them)."""
    try:
        _check_lengths(raw)
        obj = _Loader(raw).load()
        return _Resolver(max_depth, max_items)(obj)
    except DataError as e:
        raise DataError(f"unsafe or corrupt pickle: {e}", path=path) from None
    except pickle.UnpicklingError as e:
        raise DataError(f"unsafe or corrupt pickle: {e}", path=path) from None
    except Exception as e:  # noqa: BLE001 (MemoryError, OverflowError, ...)
        msg = str(e)[:200]
        raise DataError(
            f"corrupt pickle ({type(e).__name__}: {msg})", path=path
        ) from None
