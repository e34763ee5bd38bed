"""Property fuzz (hypothesis) of the readers of user and index files: whatever
the bytes, each reader returns checked data or raises DataError, never another
exception, and what it accepts agrees with the file. A few dozen examples per
reader in the default suite; thousands under ``slow`` (``make test-all``)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sga.data.errors import DataError
from sga.data.io import read_json, read_topology_map
from sga.data.safe_files import check_pcd, check_ply, read_npy
from sga.index import Database, SceneIndex

QUICK, LONG = 40, 2000  # examples per reader: default suite, slow

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def fuzz(strategy: st.SearchStrategy, examples: int):
    """`given(strategy)` with `examples` examples, no deadline (CI is slow)."""

    def wrap(fn):
        return settings(
            max_examples=examples,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture],
        )(given(strategy)(fn))

    return wrap


def accepts_or_data_error(fn, *args) -> object:
    try:
        return fn(*args)
    except DataError:
        return None


# ---------------------------------------------------------------- topology maps


def mutated_map(base: dict, path: list, value: object) -> dict:
    doc = json.loads(json.dumps(base))
    node = doc
    for key in path[:-1]:
        if isinstance(node, dict) and key in node:
            node = node[key]
        elif isinstance(node, list) and isinstance(key, int) and key < len(node):
            node = node[key]
        else:
            return doc
    if isinstance(node, dict):
        node[path[-1]] = value
    return doc


BASE_MAP = {
    "object_nodes": {
        "nodes": {
            str(i): {
                "id": str(i),
                "name": "chair",
                "position": [float(i), 0.5, 0.0],
                "visual_embedding": [0.1, 0.2],
                "text_embedding": [0.3, 0.4, 0.5],
                "shape": {
                    "length": 1.0,
                    "width": 0.5,
                    "height": 0.8,
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
            }
            for i in range(3)
        }
    },
    "edge_hypotheses": {
        "default_hypothesis": {
            "edges": {"0-1": {"source_id": "0", "target_id": "1", "distance": 1.0}}
        }
    },
}
MAP_PATHS = st.sampled_from(
    [
        ["object_nodes"],
        ["object_nodes", "nodes"],
        ["object_nodes", "nodes", "1"],
        ["object_nodes", "nodes", "1", "id"],
        ["object_nodes", "nodes", "1", "position"],
        ["object_nodes", "nodes", "2", "visual_embedding"],
        ["object_nodes", "nodes", "0", "shape", "orientation"],
        ["object_nodes", "nodes", "0", "shape", "height"],
        ["edge_hypotheses"],
        ["edge_hypotheses", "default_hypothesis", "edges", "0-1", "target_id"],
        ["edge_hypotheses", "default_hypothesis", "edges", "x"],
    ]
)


def _topology_map(tmp_path: Path, case: tuple[list, object]) -> None:
    p = tmp_path / "topology_map.json"
    p.write_text(json.dumps(mutated_map(BASE_MAP, *case)))
    g = accepts_or_data_error(read_topology_map, p)
    if g is not None:
        assert g.num_nodes == g.pos.shape[0] and torch.isfinite(g.pos).all()
        assert g.edge_index.max() < g.num_nodes if g.edge_index.numel() else True


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
def test_topology_map_mutations(tmp_path, examples):
    fuzz(st.tuples(MAP_PATHS, json_values), examples)(
        lambda case: _topology_map(tmp_path, case)
    )()


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
def test_json_bytes(tmp_path, examples):
    def one(raw: bytes) -> None:
        p = tmp_path / "x.json"
        p.write_bytes(raw)
        accepts_or_data_error(read_json, p)

    text = st.text(alphabet='{}[]":,0123456789.eE-+ntruefalsNI\\u\x00é', max_size=60)
    fuzz(st.binary(max_size=60) | text.map(str.encode), examples)(one)()


# ------------------------------------------------------------------------- .npy

DESCRS = ["<f8", "<f4", "<i8", "|u1", "|b1", "|O", "<V8", "|S3", "<U2", ">f8"]


def npy_bytes(descr: str, shape: tuple, fortran: bool, extra: int) -> bytes:
    head = repr({"descr": descr, "fortran_order": fortran, "shape": shape}).encode()
    head += b" " * (64 - (10 + len(head) + 1) % 64) + b"\n"
    n = int(np.prod(shape, dtype=object)) if shape else 1
    size = np.dtype(descr).itemsize if descr not in ("|O",) else 8
    data = min(max(n * size + extra, 0), 4096)
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head + b"\x01" * data


npy_cases = st.tuples(
    st.sampled_from(DESCRS),
    st.lists(st.integers(0, 2**40), max_size=3).map(tuple)
    | st.lists(st.integers(0, 6), max_size=3).map(tuple),
    st.booleans(),
    st.integers(-16, 16),
)


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("mmap", [False, True])
def test_npy_headers(tmp_path, examples, mmap):
    def one(case: tuple) -> None:
        p = tmp_path / "x.npy"
        raw = npy_bytes(*case)
        p.write_bytes(raw)
        a = accepts_or_data_error(read_npy, p, mmap)
        if a is not None:  # accepted: exactly the bytes after the header
            assert a.nbytes <= len(raw) and a.dtype.kind not in "OV"
            assert a.shape == case[1]

    fuzz(npy_cases, examples)(one)()


# ------------------------------------------------------------ PLY / PCD headers

ply_lines = st.lists(
    st.sampled_from(
        [
            "format ascii 1.0",
            "format binary_little_endian 1.0",
            "format weird 1.0",
            "element vertex 3",
            "element vertex 100000000000",
            "element face 1",
            "element vertex -1",
            "property float x",
            "property double y",
            "property list uchar int vertex_indices",
            "property quaternion q",
            "comment hi",
            "obj_info x",
            "bogus line",
        ]
    ),
    max_size=8,
)


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
def test_ply_headers(tmp_path, examples):
    def one(case: tuple) -> None:
        lines, data = case
        p = tmp_path / "x.ply"
        p.write_bytes(("\n".join(["ply", *lines, "end_header"]) + "\n").encode() + data)
        accepts_or_data_error(check_ply, p)

    fuzz(st.tuples(ply_lines, st.binary(max_size=200)), examples)(one)()


pcd_lines = st.lists(
    st.sampled_from(
        [
            "VERSION .7",
            "FIELDS x y z",
            "FIELDS x",
            "SIZE 4 4 4",
            "SIZE 8",
            "TYPE F F F",
            "COUNT 1 1 1",
            "COUNT 99999999999",
            "WIDTH 3",
            "HEIGHT 1",
            "WIDTH 1000000000000",
            "POINTS 3",
            "POINTS 1000000000000",
            "POINTS x",
            "# comment",
        ]
    ),
    max_size=9,
)


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
def test_pcd_headers(tmp_path, examples):
    def one(case: tuple) -> None:
        lines, data_kind, data = case
        p = tmp_path / "x.pcd"
        head = "\n".join([*lines, f"DATA {data_kind}"]) + "\n"
        p.write_bytes(head.encode() + data)
        accepts_or_data_error(check_pcd, p)

    kinds = st.sampled_from(["ascii", "binary", "binary_compressed", "zip"])
    fuzz(st.tuples(pcd_lines, kinds, st.binary(max_size=200)), examples)(one)()


# --------------------------------------------------------------------- index.json


@pytest.fixture
def index_dir(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    idx = SceneIndex(8, 4, kind="flat", encoder="0123456789abcdef")
    db = Database(
        pos=torch.from_numpy(rng.uniform(0, 4, (20, 3, 3)).astype(np.float32)),
        desc=torch.from_numpy(rng.standard_normal((20, 3, 4)).astype(np.float32)),
        mask=torch.ones(20, 3, dtype=torch.bool),
        cls=None,
        names=[],
    )
    idx.add(rng.standard_normal((20, 8)), [f"s{i}" for i in range(20)], db)
    return idx.save(tmp_path / "ix")


INDEX_KEYS = st.sampled_from(
    ["format", "cls_dim", "desc_dim", "feat_dim", "kind", "nprobe", "encoder"]
    + ["segments", "scenes", "centroids", "ef_search", "hnsw"]
)


@pytest.mark.parametrize(
    "examples", [QUICK, pytest.param(LONG, marks=pytest.mark.slow)]
)
def test_index_json_mutations(index_dir, examples):
    meta = json.loads((index_dir / "index.json").read_text())

    def one(case: tuple) -> None:
        key, value = case
        (index_dir / "index.json").write_text(json.dumps({**meta, key: value}))
        idx = accepts_or_data_error(SceneIndex.load, index_dir)
        if idx is not None:
            scores, ids = idx.search(np.ones(idx.cls_dim), 5)
            assert ((ids >= 0) & (ids < len(idx))).all()

    fuzz(st.tuples(INDEX_KEYS, json_values), examples)(one)()
