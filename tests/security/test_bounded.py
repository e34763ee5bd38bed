"""Every hostile file of the red-team classes is a DataError naming the file and
field, in under 5 s and 1 GB, in a memory-limited process: FIFOs, endless
devices, headers that declare more than the file holds, unbounded index
parameters, hostile sizes of registered model classes, FAISS's -1 ids, node ids
beyond int64, an index that switches off its own encoder check, absurd
positions, links out of a folder, JSON that is not a DSG."""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import re
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from _limits import run_code

from _pairs import tiny_samples
from sga.data.cache import write_shard
from sga.data.errors import DataError
from sga.index import Database, SceneIndex

ENCODER = "0123456789abcdef"
HAS_FAISS = importlib.util.find_spec("faiss") is not None


def small_index(path: Path, kind: str = "flat", t: int = 60) -> Path:
    rng = np.random.default_rng(0)
    idx = SceneIndex(8, 4, kind=kind, encoder=ENCODER)
    db = Database(
        pos=torch.from_numpy(rng.uniform(0, 4, (t, 3, 3)).astype(np.float32)),
        desc=torch.from_numpy(rng.standard_normal((t, 3, 4)).astype(np.float32)),
        mask=torch.ones(t, 3, dtype=torch.bool),
        cls=None,
        names=[],
    )
    idx.add(rng.standard_normal((t, 8)), [f"s{i}" for i in range(t)], db)
    return idx.save(path)


def edit_json(path: Path, **changes) -> None:
    doc = json.loads(path.read_text())
    doc.update(changes)
    path.write_text(json.dumps(doc))


def fifo_at(path: Path) -> None:
    path.unlink()
    os.mkfifo(path)


def zero_link_at(path: Path) -> None:
    path.unlink()
    path.symlink_to("/dev/zero")


def npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    """A valid .npy header declaring `shape`, with no data after it."""
    head = repr({"descr": dtype, "fortran_order": False, "shape": shape}).encode()
    head += b" " * (64 - (10 + len(head) + 1) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head


def build_cases(tmp: Path, tiny_checkpoint) -> dict[str, tuple[str, str, str]]:
    """name -> (reader, path, what the message must say)."""
    cases = {}

    def index_case(name, edit, match, kind="flat", reader="index"):
        p = small_index(tmp / name, kind)
        edit(p)
        cases[name] = (reader, str(p), match)

    # 7. FIFOs block forever if opened for reading
    index_case("fifo segment", lambda p: fifo_at(p / "seg-00000" / "cls.npy"), "FIFO")
    d = tmp / "fifo shard"
    write_shard(tiny_samples(2), d, 1.0, 2, None, "f2s", "self", "test")
    fifo_at(d / "pos.npy")
    cases["fifo shard array"] = ("shard", str(d), "FIFO")
    fifo = tmp / "fifo.json"
    os.mkfifo(fifo)
    cases["fifo scene graph"] = ("scene graph", str(fifo), "FIFO")
    # 8. links to an endless device
    index_case(
        "endless names.json",
        lambda p: zero_link_at(p / "seg-00000" / "names.json"),
        "leads out of",
    )
    d = tmp / "endless shard"
    write_shard(tiny_samples(2), d, 1.0, 2, None, "f2s", "self", "test")
    zero_link_at(d / "info.json")
    cases["endless shard info.json"] = ("shard", str(d), "leads out of")
    endless = tmp / "endless.json"
    endless.symlink_to("/dev/zero")
    cases["endless scene graph"] = ("scene graph", str(endless), "character device")
    # 9. unbounded index parameters
    index_case(
        "ef_search 10^12",
        lambda p: edit_json(p / "index.json", ef_search=10**12),
        "ef_search",
    )
    index_case(
        "nprobe 10^30", lambda p: edit_json(p / "index.json", nprobe=10**30), "nprobe"
    )
    index_case(
        "cls_dim 2^40", lambda p: edit_json(p / "index.json", cls_dim=2**40), "cls_dim"
    )
    # 10. headers that declare more than the file holds
    ply = tmp / "huge.ply"
    ply.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 100000000\n"
        b"property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    cases["PLY declaring 10^8 vertices"] = ("cloud", str(ply), "100000000 vertex")
    pcd = tmp / "huge.pcd"
    pcd.write_bytes(
        b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        b"WIDTH 1000000000000\nHEIGHT 1\nPOINTS 1000000000000\nDATA binary\n"
    )
    cases["PCD declaring 10^12 points"] = ("cloud", str(pcd), "POINTS")
    npy = tmp / "huge.npy"
    npy.write_bytes(npy_header((10**11, 3)))
    cases["npy declaring 10^11 rows"] = ("cloud", str(npy), "the header declares")
    index_case(
        "segment array declaring 10^11 rows",
        lambda p: (p / "seg-00000" / "pos.npy").write_bytes(
            npy_header((10**11, 3), "<f4")
        ),
        "the header declares",
    )
    # 11. registered classes with hostile sizes
    doc = torch.load(tiny_checkpoint(), weights_only=True)
    for name, field, value in (
        ("width 2^20", "width", 2**20),
        ("10^5 layers", "layers", 10**5),
        ("width 4096 (in range, not the weights')", "width", 4096),
    ):
        bad = copy.deepcopy(doc)
        bad["sga_model_config"]["encoder"]["init_args"][field] = value
        p = tmp / f"{name}.ckpt"
        torch.save(bad, p)
        match = "weights do not fit" if value == 4096 else f"is beyond.*{field}|{field}"
        cases[f"checkpoint {name}"] = ("checkpoint", str(p), match)
    # 12. FAISS: a NaN IVF centroid
    if HAS_FAISS:

        def nan_centroid(p: Path) -> None:
            c = np.load(p / "centroids.npy")
            c[0, 0] = np.nan
            np.save(p / "centroids.npy", c)

        index_case("NaN IVF centroid", nan_centroid, "centroids", kind="ivf")
    # 13. not a .npy
    for name, raw in (
        ("0-byte .npy", b""),
        (".npz named .npy", b"PK\x03\x04" + b"\x00" * 60),
    ):
        p = tmp / f"{name}.npy"
        p.write_bytes(raw)
        cases[name] = ("cloud", str(p), "empty|not a .npy")
    # 14. node ids beyond what float64 holds exactly
    p = tmp / "ids.npy"
    np.save(p, np.array([[0, 0, 0, 2.0**63]] * 4))
    cases["node id 2^63 in a [P, 4] cloud"] = ("cloud", str(p), "2\\^53")
    # 15. an index that switches off its own encoder check
    index_case(
        "empty encoder field",
        lambda p: edit_json(p / "index.json", encoder=""),
        "encoder",
    )

    # 16. absurd positions, a segment folder linking out of the index
    def far(p: Path) -> None:
        a = np.load(p / "seg-00000" / "pos.npy")
        a[0, 0] = 3e38
        np.save(p / "seg-00000" / "pos.npy", a)

    index_case("positions of 3e38", far, "positions beyond", reader="index graphs")

    def out_of_index(p: Path) -> None:
        outside = tmp / "outside-segment"
        (p / "seg-00000").rename(outside)
        (p / "seg-00000").symlink_to(outside)

    index_case("segment folder linking out", out_of_index, "leads out of")
    # 17. JSON without object_nodes that is not a DSG
    p = tmp / "other.json"
    p.write_text(json.dumps({"hello": [1, 2, 3]}))
    cases["JSON that is no scene graph"] = ("scene graph", str(p), "neither")
    return cases


READERS = """
import json, resource, time
from pathlib import Path
from sga.data.errors import DataError
from sga.data.cache import Shard
from sga.data.io import read_scene_graph
from sga.data.io import read_cloud
from sga.pipelines.aligner import Aligner
from sga.index import SceneIndex

def index_graphs(p):
    idx = SceneIndex.load(p)
    return idx.graphs(range(len(idx)))

READ = {
    "index": SceneIndex.load,
    "index graphs": index_graphs,
    "shard": lambda p: Shard(Path(p)),
    "scene graph": read_scene_graph,
    "cloud": read_cloud,
    "checkpoint": Aligner.load,
}

def peak():  # KiB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

base = peak()
res = {}
for name, (reader, path, match) in CASES.items():
    t = time.perf_counter()
    try:
        READ[reader](path)
        res[name] = ["read", 0.0, 0, ""]
    except DataError as e:
        res[name] = ["DataError", time.perf_counter() - t, peak() - base, str(e)]
    except BaseException as e:
        res[name] = [type(e).__name__, time.perf_counter() - t, 0, str(e)[:300]]
print(json.dumps(res))
"""


def test_every_hostile_file_is_a_bounded_data_error(tmp_path, tiny_checkpoint):
    cases = build_cases(tmp_path, tiny_checkpoint)
    out = run_code(f"CASES = {cases!r}\n" + READERS, timeout=600)
    assert out.keys() == cases.keys()
    bad = []
    for name, (kind, seconds, kib, msg) in out.items():
        reader, path, match = cases[name]
        if kind != "DataError":
            bad.append(f"{name}: {kind} {msg}")
        elif path not in msg and Path(path).name not in msg:
            bad.append(f"{name}: the message names no file: {msg}")
        elif not re.search(match, msg):
            bad.append(f"{name}: {match!r} not in {msg}")
        elif seconds >= 5 or kib >= 1 << 20:
            bad.append(f"{name}: {seconds:.1f} s, {kib / 1024:.0f} MiB")
    assert not bad, "\n".join(bad)


@pytest.mark.skipif(not HAS_FAISS, reason="FAISS (sga[faiss]) is not installed")
def test_faiss_no_result_ids_are_dropped(tmp_path):
    """HNSW links that leave scenes unreachable: FAISS answers -1 for the rest
    of the Top-K; the search drops them instead of handing out scene id -1."""
    p = small_index(tmp_path / "hx", "hnsw", t=40)
    links = next(p.glob("hnsw-*"))
    nb = np.load(links / "neighbors.npy")
    np.save(links / "neighbors.npy", np.full_like(nb, -1))  # no scene links
    idx = SceneIndex.load(p)
    scores, ids = idx.search(np.random.default_rng(0).standard_normal((3, 8)), 10)
    assert ids.shape[1] >= 1 and (ids >= 0).all()
    assert idx.names_of(ids[0]) and len(idx.graphs(ids[0])) == ids.shape[1]


def test_int64_node_ids_stay_exact(tmp_path):
    from sga.data.io import read_cloud

    big = np.iinfo(np.int64).max
    p = tmp_path / "ids.npy"
    np.save(p, np.array([[0, 0, 0, big], [1, 0, 0, 0], [0, 1, 0, 7]], dtype=np.int64))
    _, ids = read_cloud(p)
    assert ids.tolist() == [str(big), "", "7"]
    np.save(p, np.array([[0, 0, 0, 2**64 - 1]] * 3, dtype=np.uint64))
    with pytest.raises(DataError, match="beyond int64"):
        read_cloud(p)


def test_ef_search_and_nprobe_from_the_command_line_are_bounded():
    idx = SceneIndex(8, 4)
    with pytest.raises(ValueError, match="ef_search must lie in"):
        idx.set_ef_search(10**9)
    with pytest.raises(ValueError, match="nprobe must lie in"):
        idx.set_nprobe(0)
