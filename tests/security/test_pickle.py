"""The exact unpickler: plain data loads exactly; everything else is a DataError
naming the file, fast, without executing, allocating or crashing."""

from __future__ import annotations

import collections
import pickle
import struct
from pathlib import Path

import numpy as np
import pytest
from _limits import run_code

from sga.data.errors import DataError
from sga.data.safe_pickle import load_plain_pickle


def _plain() -> list:
    return [
        {
            "f8": np.arange(6.0).reshape(2, 3),
            "f4": np.ones((3, 2), dtype=np.float32),
            "big_endian": np.arange(4, dtype=">i4"),
            "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
            "bool": np.array([True, False]),
            "unicode": np.array(["ab", "c"]),
            "bytes": np.array([b"xy"]),
            "scalar": np.int64(3),
            "float": np.float64(1.5),
            "empty": np.zeros((0, 384)),
            "py": [1, 2.5, "s", None, True, (1, 2), {1, 2}, frozenset({3}), 1 + 2j],
            "bytearray": bytearray(b"ab"),
            "ordered": collections.OrderedDict(a=1),
        }
    ]


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return (
            type(a) is type(b)
            and a.keys() == b.keys()
            and all(_same(a[k], b[k]) for k in a)
        )
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_plain_data_round_trips_exactly_under_every_protocol(tmp_path, protocol):
    data = _plain()
    p = tmp_path / "x.pkl"
    p.write_bytes(pickle.dumps(data, protocol=protocol))
    out = load_plain_pickle(p)
    assert _same(out, data)
    assert out[0]["f8"].flags.writeable and out[0]["fortran"].flags.f_contiguous


def test_the_real_numpy1_sample_loads_as_pickle_would(pkl_example):
    for p in sorted((pkl_example / "pkl").glob("*.pkl")):
        assert _same(load_plain_pickle(p), pickle.loads(p.read_bytes()))


def _array_pickle(shape_op: bytes) -> bytes:
    """A protocol-2 array pickle whose declared shape is replaced by `shape_op`."""
    raw = pickle.dumps(np.zeros((2, 3)), protocol=2)
    assert raw.count(b"K\x02K\x03\x86") == 1
    return raw.replace(b"K\x02K\x03\x86", shape_op)


def _nested(depth: int) -> bytes:
    return b"\x80\x02" + b"(" * depth + b"l" * depth + b"."


def _amplified() -> bytes:
    a: list = []
    for _ in range(60):
        a = [a, a]  # 2^60 entries as a tree, 60 lists in the memo
    return pickle.dumps(a)


PAYLOADS = {
    "os.system reducer": b"cos\nsystem\n(S'touch SENTINEL'\ntR.",
    "eval reducer (protocol 4)": pickle.dumps(eval, protocol=4)[:-1]
    + b"\x8c\x0bprint('x')\x85R.",
    "numpy submodule": b"\x80\x04\x8c\x13numpy.f2py.__main__\x8c\x04main\x93.",
    "numpy DType class": b"cnumpy.dtypes\nFloat64DType\n.",
    "numpy.ndarray called": b"cnumpy\nndarray\n(J\x00\xe1\xf5\x05tR.",
    "object array": pickle.dumps(np.array([1, "a"], dtype=object)),
    "dtype with object fields": pickle.dumps(
        np.zeros(2, dtype=[("a", "f8"), ("b", "O")])
    ),
    "void dtype": pickle.dumps(np.zeros(2, dtype="V8")),
    "10^8 x 3 doubles declared": _array_pickle(b"J\x00\xe1\xf5\x05K\x03\x86"),
    "10^12 elements declared": _array_pickle(
        b"\x8a\x06\x00\x10\xa5\xd4\xe8\x00K\x03\x86"
    ),
    "negative dimension": _array_pickle(b"J\xff\xff\xff\xffK\x03\x86"),
    "frame of 2^62 bytes": b"\x80\x04\x95" + struct.pack("<Q", 2**62) + b"N.",
    "bytes8 of 2^62": b"\x80\x04\x8e" + struct.pack("<Q", 2**62) + b".",
    "unicode8 of 2^63-1": b"\x80\x04\x8d" + struct.pack("<Q", 2**63 - 1) + b".",
    "bytearray8 of 2^62": b"\x80\x05\x96" + struct.pack("<Q", 2**62) + b".",
    "long4 of 2^31": b"\x80\x02\x8b" + struct.pack("<i", 2**31 - 1) + b".",
    "bytearray(2^30)": b"cbuiltins\nbytearray\n(J\x00\x00\x00\x40tR.",
    "memo-amplified list": _amplified(),
    "nesting 100000 deep": _nested(100_000),
    "400-digit integer": b"L" + b"9" * 400 + b"L\n.",
    "5000-digit integer": b"L" + b"9" * 5000 + b"L\n.",
    "persistent id": b"\x80\x02X\x01\x00\x00\x00aQ.",
    "truncated": pickle.dumps(np.zeros(1000), protocol=4)[:500],
    "empty file": b"",
    "not a pickle": b"hello world",
}


def test_every_payload_is_a_data_error_in_a_limited_process(tmp_path):
    """One subprocess under the 3 GB address-space limit loads every payload."""
    files = {}
    for i, (name, raw) in enumerate(PAYLOADS.items()):
        p = tmp_path / f"p{i}.pkl"
        p.write_bytes(raw.replace(b"SENTINEL", str(tmp_path / "RAN").encode()))
        files[name] = str(p)
    out = run_code(
        f"""
        import json, time
        from sga.data.errors import DataError
        from sga.data.safe_pickle import load_plain_pickle
        res = {{}}
        for name, path in {files!r}.items():
            t = time.perf_counter()
            try:
                load_plain_pickle(path)
                res[name] = ["loaded", 0.0, ""]
            except DataError as e:
                res[name] = ["DataError", time.perf_counter() - t, str(e)]
            except BaseException as e:
                res[name] = [type(e).__name__, 0.0, str(e)[:200]]
        print(json.dumps(res))
        """
    )
    for name, (kind, seconds, msg) in out.items():
        assert kind == "DataError", f"{name}: {kind} {msg}"
        assert files[name] in msg, f"{name}: the message names no file: {msg}"
        assert seconds < 5, f"{name}: {seconds:.1f} s"
    assert not (tmp_path / "RAN").exists()


def test_reading_errors_name_the_file(tmp_path):
    with pytest.raises(DataError, match="cannot read"):
        load_plain_pickle(tmp_path / "missing.pkl")
    p = tmp_path / "x.pkl"
    p.write_bytes(pickle.dumps(Path("/")))
    with pytest.raises(DataError, match="refusing to load pathlib") as e:
        load_plain_pickle(p)
    assert e.value.path == str(p)


def test_bounds_are_parameters(tmp_path):
    p = tmp_path / "x.pkl"
    p.write_bytes(pickle.dumps([[[[1]]]]))
    with pytest.raises(DataError, match="deeper than 2"):
        load_plain_pickle(p, max_depth=2)
    p.write_bytes(pickle.dumps(list(range(100))))
    with pytest.raises(DataError, match="more than 50 items"):
        load_plain_pickle(p, max_items=50)
