"""SceneIndex: exact, IVF and HNSW search, disk round trip with segments and
stored HNSW links, rerank on candidates read from disk equal to the in-memory
rerank, crafted files (HNSW links included) refused."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from sga.data.durable import COMPLETE
from sga.data.errors import DataError
from sga.data.scene_graph import knn_edges
from sga.index import (
    SceneIndex,
    build_database,
    build_index,
    encoder_id,
    nlist_for,
    rerank,
)
from sga.models import (
    CosineMatcher,
    DGSAEncoder,
    LightGlue3D,
    PairModel,
    SceneEmbedding,
)
from sga.models.retrieval_model import SceneRetrievalModel

D = 16


def clustered(n: int, dim: int = 32, rooms: int = 40, seed: int = 0) -> np.ndarray:
    """Unit vectors around `rooms` centres (several scans per room)."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((rooms, dim))
    x = centres[rng.integers(0, rooms, n)] + 0.35 * rng.standard_normal((n, dim))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def fake_db(t: int, nodes: int = 3, desc_dim: int = 4, seed: int = 0):
    """A Database of `t` graphs with 1..nodes real nodes (random values)."""
    from sga.index import Database

    g = torch.Generator().manual_seed(seed)
    counts = torch.randint(1, nodes + 1, (t,), generator=g)
    mask = torch.arange(nodes) < counts[:, None]
    return Database(
        pos=torch.randn(t, nodes, 3, generator=g) * mask[..., None],
        desc=torch.randn(t, nodes, desc_dim, generator=g) * mask[..., None],
        mask=mask,
        cls=None,
    )


ENCODER = "0123456789abcdef"  # an encoder_id (these indexes have no encoder)


def index_of(x: np.ndarray, kind: str, **kw) -> SceneIndex:
    idx = SceneIndex(x.shape[1], 4, kind=kind, **{"encoder": ENCODER, **kw})
    idx.add(x, [f"s{i}" for i in range(len(x))], fake_db(len(x)))
    return idx


def test_flat_search_is_exact_cosine_top_k():
    x = clustered(300)
    idx = index_of(x, "flat")
    q = clustered(5, seed=1) * 3.0  # any scale: queries are normalised
    scores, ids = idx.search(q, 7)
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    want = torch.topk(torch.from_numpy(qn @ x.T), 7)
    assert torch.equal(ids, want.indices)
    torch.testing.assert_close(scores, want.values)
    assert idx.search(q, 1000)[1].shape == (5, 300)  # k capped at T


def test_ivf_recall_and_exactness_when_every_cell_is_scanned():
    pytest.importorskip("faiss")
    x = clustered(4000)
    q = clustered(50, seed=3)
    exact = index_of(x, "flat").search(q, 20)[1]
    ivf = index_of(x, "ivf", nprobe=8)
    assert len(ivf.centroids if ivf.centroids is not None else []) == 0
    got = ivf.search(q, 20)[1]
    assert len(ivf.centroids) == nlist_for(4000)
    recall = np.mean(
        [len(set(a) & set(b)) / 20 for a, b in zip(got.tolist(), exact.tolist())]
    )
    assert recall >= 0.9, recall
    ivf.nprobe = len(ivf.centroids)
    ivf.rebuild()
    assert torch.equal(ivf.search(q, 20)[1], exact)  # all cells: exact


def test_auto_switches_to_hnsw_at_the_threshold(monkeypatch):
    pytest.importorskip("faiss")
    import sga.index.store as si

    monkeypatch.setattr(si, "HNSW_MIN", 500)
    idx = index_of(clustered(400), "auto")
    idx.search(clustered(1), 5)
    assert idx.resolved_kind == "flat" and idx._index is None
    idx.add(clustered(200, seed=5), [f"n{i}" for i in range(200)], fake_db(200))
    assert idx.resolved_kind == "hnsw"
    idx.search(clustered(1), 5)
    assert idx._index is not None and idx._index.ntotal == 600
    assert idx._flat is None


def recall(got: torch.Tensor, exact: torch.Tensor) -> float:
    k = exact.shape[1]
    pairs = zip(got.tolist(), exact.tolist(), strict=True)
    return float(np.mean([len(set(a) & set(b)) / k for a, b in pairs]))


def test_hnsw_links_are_stored_restored_and_extended(tmp_path):
    pytest.importorskip("faiss")
    x = clustered(3000)
    q = clustered(50, seed=3)
    exact = index_of(x, "flat").search(q, 20)[1]
    idx = index_of(x[:2000], "hnsw")
    first = index_of(x[:2000], "flat").search(q, 20)[1]
    assert recall(idx.search(q, 20)[1], first) >= 0.8
    idx.save(tmp_path / "ix")
    meta = json.loads((tmp_path / "ix" / "index.json").read_text())
    assert meta["hnsw"].startswith("hnsw-000002000-")
    loaded = SceneIndex.load(tmp_path / "ix")
    assert loaded.links is not None and len(loaded.links) == 2000
    before = idx.search(q, 20)
    after = loaded.search(q, 20)  # the stored graph, not a new one
    assert torch.equal(before[1], after[1])
    torch.testing.assert_close(before[0], after[0])
    # extended: the stored links for the first 2000, the rest inserted
    loaded.add(x[2000:], [f"t{i}" for i in range(1000)], fake_db(1000, seed=1))
    grown = loaded.search(q, 20)[1]
    assert recall(grown, exact) >= 0.8  # near-equal vectors: see ef_search below
    loaded.save(tmp_path / "ix")
    folders = sorted(p.name for p in (tmp_path / "ix").glob("hnsw-*"))
    assert len(folders) == 1 and folders[0].startswith("hnsw-000003000-")
    assert torch.equal(SceneIndex.load(tmp_path / "ix").search(q, 20)[1], grown)
    # a rebuild inserts every vector again, the same way every time
    a, b = SceneIndex.load(tmp_path / "ix"), SceneIndex.load(tmp_path / "ix")
    a.rebuild()
    b.rebuild()
    assert torch.equal(a.search(q, 20)[1], b.search(q, 20)[1])
    a.save(tmp_path / "copy")
    b.save(tmp_path / "copy2")
    la, lb = (SceneIndex.load(tmp_path / n).links for n in ("copy", "copy2"))
    np.testing.assert_array_equal(la.neighbors, lb.neighbors)
    # more candidates per query: recall never falls
    loaded = SceneIndex.load(tmp_path / "ix")
    loaded.set_ef_search(16)
    low = recall(loaded.search(q, 20)[1], exact)
    loaded.set_ef_search(256)
    assert recall(loaded.search(q, 20)[1], exact) >= max(low, 0.95)


def test_save_load_add_keeps_ids_names_and_results(tmp_path):
    pytest.importorskip("faiss")
    x = clustered(3000)
    idx = index_of(x[:2000], "ivf")
    q = clustered(20, seed=7)
    idx.save(tmp_path / "ix")
    first = SceneIndex.load(tmp_path / "ix")
    assert len(first) == 2000 and first.names_of([0, 1999]) == ["s0", "s1999"]
    # extend the loaded index incrementally and save: one more segment
    first.add(x[2000:], [f"t{i}" for i in range(1000)], fake_db(1000, seed=1))
    before = first.search(q, 10)
    first.save(tmp_path / "ix")
    meta = json.loads((tmp_path / "ix" / "index.json").read_text())
    assert meta["segments"] == ["seg-00000", "seg-00001"] and meta["scenes"] == 3000
    again = SceneIndex.load(tmp_path / "ix")
    after = again.search(q, 10)
    assert torch.equal(before[1], after[1])  # same centroids: the same index
    assert again.names_of([2000]) == ["t0"]
    # stored graphs come back as they were given (float16 descriptors)
    db = fake_db(1000, seed=1)
    got = again.graphs([2000, 2999])
    for r, i in enumerate((0, 999)):
        n = int(db.mask[i].sum())
        assert got.mask[r].sum() == n
        torch.testing.assert_close(got.pos[r, :n], db.pos[i, :n])
        torch.testing.assert_close(
            got.desc[r, :n], db.desc[i, :n], atol=2e-3, rtol=1e-3
        )
    # a rebuild is deterministic
    a, b = SceneIndex.load(tmp_path / "ix"), SceneIndex.load(tmp_path / "ix")
    a.rebuild()
    b.rebuild()
    np.testing.assert_array_equal(a.centroids, b.centroids)


def random_graph(n: int, g: torch.Generator) -> dict:
    pos = torch.rand(n, 3, generator=g) * 4
    return {
        "pos": pos,
        "vl": torch.randn(n, 8, generator=g),
        "text": torch.randn(n, 6, generator=g),
        "size": torch.rand(n, 3, generator=g),
        "edge_index": knn_edges(pos, 3, 3.0),
    }


@pytest.mark.parametrize("matcher", ["L", "H+prior"])
def test_rerank_on_the_index_equals_the_in_memory_rerank(tmp_path, matcher):
    torch.manual_seed(0)
    enc = DGSAEncoder(vl_dim=8, text_dim=6, heads=2, layers=1, width=D, out_dim=D)
    m = (
        CosineMatcher(D)
        if matcher == "L"
        else LightGlue3D(D, layers=1, heads=2, zero_shot_prior=True)
    )
    pair = PairModel(enc, m).eval()
    cls_model = SceneRetrievalModel(enc, SceneEmbedding(D, heads=2, layers=1)).eval()
    g = torch.Generator().manual_seed(1)
    graphs = [
        random_graph(int(torch.randint(3, 9, (1,), generator=g)), g) for _ in range(30)
    ]
    names = [f"scene{i:04d}_00" for i in range(30)]
    idx = build_index(pair, graphs, cls_model, names, kind="flat", chunk=7)
    assert idx.encoder == encoder_id(enc) and idx.feat_dim == (
        0 if matcher == "L" else 14
    )
    idx.save(tmp_path / "ix")
    loaded = SceneIndex.load(tmp_path / "ix")
    loaded.check_encoder(enc)
    db = build_database(pair, graphs, cls_model, names)
    for qi in (0, 5, 17):
        query = {k: v for k, v in graphs[qi].items()}
        query["pos"] = query["pos"] + 0.01
        ref = rerank(pair, query, db, "weighted", k=6, retrieval_model=cls_model)
        got = rerank(pair, query, loaded, "weighted", k=6, retrieval_model=cls_model)
        assert got["candidates"].tolist() == ref["candidates"].tolist()
        assert got["best"] == ref["best"] and got["name"] == names[ref["best"]]
        # float16 storage of the node descriptors: scores agree closely
        torch.testing.assert_close(got["scores"], ref["scores"], atol=2e-2, rtol=2e-2)
        assert 0 < got["filter_s"] < got["time_s"]
    other = DGSAEncoder(vl_dim=8, text_dim=6, heads=2, layers=1, width=D, out_dim=D)
    with pytest.raises(DataError, match="another alignment encoder"):
        loaded.check_encoder(other)


# -- crafted files ----------------------------------------------------------
@pytest.fixture
def saved(tmp_path):
    idx = index_of(clustered(50, dim=8), "flat")
    return idx.save(tmp_path / "ix")


def test_an_object_array_is_refused_without_running_it(saved, tmp_path):
    sentinel = tmp_path / "RAN"

    class Boom:
        def __reduce__(self):
            return (open, (str(sentinel), "w"))

    arr = np.empty(1, dtype=object)
    arr[0] = Boom()
    np.save(saved / "seg-00000" / "desc.npy", arr, allow_pickle=True)
    with pytest.raises(DataError, match="not a plain numeric dtype") as e:
        SceneIndex.load(saved)
    assert e.value.path.endswith("desc.npy") and not sentinel.exists()


@pytest.mark.parametrize(
    "edit,match,where",
    [
        (
            lambda d: np.save(
                d / "seg-00000" / "cls.npy", np.zeros((50, 9), np.float32)
            ),
            "expected float32",
            "cls.npy",
        ),
        (
            lambda d: np.save(d / "seg-00000" / "ptr.npy", np.arange(51)[::-1].copy()),
            "start at 0",
            "ptr.npy",
        ),
        (
            lambda d: np.save(
                d / "seg-00000" / "pos.npy", np.zeros((1, 3), np.float64)
            ),
            "expected float32",
            "pos.npy",
        ),
        (
            lambda d: (d / "seg-00000" / "names.json").write_text('["a"]'),
            "list of 50",
            "names.json",
        ),
        (
            lambda d: (d / "index.json").write_text('{"format": 99}'),
            "index format",
            "index.json",
        ),
        (
            lambda d: (d / "index.json").write_text("[1, NaN]"),
            "not a JSON number",
            "index.json",
        ),
    ],
)
def test_malformed_files_name_the_file(saved, edit, match, where):
    edit(saved)
    with pytest.raises(DataError, match=match) as e:
        SceneIndex.load(saved)
    assert e.value.path.endswith(where)


def test_non_unit_or_nan_vectors_are_refused_at_the_first_search(saved):
    v = np.load(saved / "seg-00000" / "cls.npy")
    v[3] = np.nan
    np.save(saved / "seg-00000" / "cls.npy", v)
    idx = SceneIndex.load(saved)  # opening reads no vector
    with pytest.raises(DataError, match="unit norm") as e:
        idx.search(np.ones(8), 3)
    assert e.value.path.endswith("cls.npy")


def test_non_finite_stored_nodes_are_refused_when_read(saved):
    d = np.load(saved / "seg-00000" / "desc.npy")
    d[0] = np.inf
    np.save(saved / "seg-00000" / "desc.npy", d)
    idx = SceneIndex.load(saved)
    idx.graphs([1])  # other scenes read fine
    with pytest.raises(DataError, match="non-finite"):
        idx.graphs([0])


@pytest.fixture
def saved_hnsw(tmp_path):
    pytest.importorskip("faiss")
    idx = index_of(clustered(600, dim=8), "hnsw")
    path = idx.save(tmp_path / "hx")
    links = json.loads((path / "index.json").read_text())["hnsw"]
    return path, path / links


def _edit_array(name: str, change):
    def edit(d):
        a = np.load(d / f"{name}.npy")
        np.save(d / f"{name}.npy", change(a))

    return edit


@pytest.mark.parametrize(
    "edit,match,where",
    [
        (
            _edit_array("neighbors", lambda a: np.where(a == a.max(), 10**6, a)),
            "names no stored scene",
            "neighbors.npy",
        ),
        (
            _edit_array("neighbors", lambda a: a[:-1].copy()),
            "links, got",
            "neighbors.npy",
        ),
        (
            _edit_array("levels", lambda a: np.where(np.arange(len(a)) == 0, 99, a)),
            "levels must lie",
            "levels.npy",
        ),
        (
            _edit_array("offsets", lambda a: a * 2),
            "offsets must",
            "offsets.npy",
        ),
        (
            _edit_array("levels", lambda a: a.astype(np.int64)),
            "expected int32",
            "levels.npy",
        ),
        ("upper-link", "has no level", "neighbors.npy"),
        ("entry", "entry point", "graph.json"),
        (
            lambda d: (d / "graph.json").write_text('{"m": true}'),
            "must be a count",
            "graph.json",
        ),
    ],
)
def test_crafted_hnsw_links_are_refused(saved_hnsw, edit, match, where):
    path, links = saved_hnsw
    graph = json.loads((links / "graph.json").read_text())
    levels = np.load(links / "levels.npy")
    if edit == "upper-link":  # a level-1 slot naming a level-0-only scene
        off, nb = np.load(links / "offsets.npy"), np.load(links / "neighbors.npy")
        upper = int(np.flatnonzero(levels >= 2)[0])
        nb[off[upper] + 2 * graph["m"]] = int(np.flatnonzero(levels == 1)[0])
        np.save(links / "neighbors.npy", nb)
    elif edit == "entry":
        graph["entry_point"] = int(np.flatnonzero(levels == 1)[0])
        (links / "graph.json").write_text(json.dumps(graph))
    else:
        edit(links)
    with pytest.raises(DataError, match=match) as e:
        SceneIndex.load(path)
    assert e.value.path.endswith(where)


def test_an_index_json_naming_other_links_is_refused(saved_hnsw):
    path, links = saved_hnsw
    meta = json.loads((path / "index.json").read_text())
    meta["hnsw"] = "../../etc"
    (path / "index.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="must be null or hnsw-") as e:
        SceneIndex.load(path)
    assert e.value.field == "hnsw"


def test_an_interrupted_hnsw_save_keeps_the_old_links(saved_hnsw, monkeypatch):
    import sga.index.store as si

    path, links = saved_hnsw
    q = clustered(5, dim=8, seed=4)
    want = SceneIndex.load(path).search(q, 5)[1]
    idx = SceneIndex.load(path)
    idx.add(clustered(5, dim=8, seed=9), list("abcde"), fake_db(5))
    idx.search(q, 5)
    real_save = si.np.save

    def boom(p, a, **kw):
        if Path(p).parent.name.startswith(".hnsw-"):
            raise KeyboardInterrupt
        real_save(p, a, **kw)

    monkeypatch.setattr(si.np, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        idx.save(path)
    monkeypatch.undo()
    again = SceneIndex.load(path)
    assert len(again) == 600 and links.is_dir()
    assert torch.equal(again.search(q, 5)[1], want)
    assert [p.name for p in path.iterdir() if p.name.startswith(".")] == [COMPLETE]


def test_an_interrupted_save_leaves_the_index_as_it_was(saved, monkeypatch):
    import sga.index.store as si

    idx = SceneIndex.load(saved)
    idx.add(clustered(5, dim=8, seed=9), list("abcde"), fake_db(5))

    def boom(path, a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(si.np, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        idx.save(saved)
    monkeypatch.undo()
    again = SceneIndex.load(saved)
    assert len(again) == 50 and not (saved / "seg-00001").exists()
    assert [p.name for p in saved.iterdir() if p.name.startswith(".")] == [COMPLETE]


def write_chairs(path: Path, rng: np.random.Generator):
    """A random graph of 4-8 chairs (256-d VL, 384-d text) written to `path`."""
    from sga.data.io import write_topology_map
    from sga.data.scene_graph import SceneGraph

    n = int(rng.integers(4, 9))
    g = SceneGraph(
        ids=[str(i) for i in range(n)],
        names=["chair"] * n,
        pos=rng.uniform(0, 4, (n, 3)),
        vl=rng.standard_normal((n, 256)),
        text=rng.standard_normal((n, 384)),
        size=rng.uniform(0.2, 1, (n, 3)),
    )
    write_topology_map(g, path)
    return g


def test_the_command_builds_extends_and_queries_an_index(
    tmp_path, retrieval_checkpoints, capsys
):
    from sga.data.scene_graph import SceneGraph
    from sga.index.cli import main

    a, r = retrieval_checkpoints("cosine", shared=True)
    rng = np.random.default_rng(0)

    def write(name: str) -> SceneGraph:
        return write_chairs(tmp_path / "maps" / name / "topology_map.json", rng)

    graphs = {f"scene{i:04d}_00": write(f"scene{i:04d}_00") for i in range(6)}
    common = ["--align-ckpt", str(a), "--retrieval-ckpt", str(r)]
    out = main(
        ["build", *common, "--out", str(tmp_path / "ix"), str(tmp_path / "maps")]
    )
    assert out["scenes"] == 6
    extra = tmp_path / "more"
    graphs["late"] = write("../more/late")
    out = main(["build", *common, "--out", str(tmp_path / "ix"), "--add", str(extra)])
    assert out["scenes"] == 7 and SceneIndex.load(tmp_path / "ix").names_of([6]) == [
        "late"
    ]
    query = tmp_path / "maps" / "scene0003_00" / "topology_map.json"
    res = main(["query", *common, "--index", str(tmp_path / "ix"), str(query),
                "--k", "3", "--out", str(tmp_path / "res.json")])  # fmt: skip
    assert len(res["candidates"]) == 3 and res["best"] == res["candidates"][0]["name"]
    assert json.loads((tmp_path / "res.json").read_text())["best"] == res["best"]
    # the scene itself is its own best CLS match (same graph, same encoder)
    assert "scene0003_00" in [c["name"] for c in res["candidates"]]
    # a query with text of another width is re-embedded, as build re-embeds
    from dataclasses import replace

    from sga.data.io import read_scene_graph, write_topology_map

    g = read_scene_graph(query)
    wide = tmp_path / "wide.json"
    write_topology_map(replace(g, text=rng.standard_normal((g.num_nodes, 768))), wide)
    capsys.readouterr()
    res3 = main(["query", *common, "--index", str(tmp_path / "ix"), str(wide),
                 "--k", "3"])  # fmt: skip
    assert len(res3["candidates"]) == 3
    assert "embedded with SBERT" in capsys.readouterr().err
    if importlib.util.find_spec("faiss") is not None:  # the same on an HNSW index
        hx = str(tmp_path / "hx")
        main(["build", *common, "--out", hx, "--kind", "hnsw", "--ef-search", "32",
              str(tmp_path / "maps")])  # fmt: skip
        meta = json.loads((tmp_path / "hx" / "index.json").read_text())
        assert meta["kind"] == "hnsw" and meta["ef_search"] == 32 and meta["hnsw"]
        res2 = main(["query", *common, "--index", hx, str(query), "--k", "3"])
        assert res2["candidates"][0]["name"] == res["candidates"][0]["name"]
    # another alignment checkpoint than the index's: a clear error, exit 2
    a2, r2 = retrieval_checkpoints("lightglue")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["query", "--align-ckpt", str(a2), "--retrieval-ckpt", str(r2),
              "--index", str(tmp_path / "ix"), str(query)])  # fmt: skip
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "another alignment encoder" in err and "index.json" in err


def test_two_concurrent_adds_keep_every_scene(tmp_path, retrieval_checkpoints):
    """Two real `sga.index build --add` processes on one index at once: each
    reads the index under its writer lock, so both runs' scenes are kept
    (before the lock, one run's scenes were lost)."""
    import subprocess
    import sys
    import time

    from sga.data.durable import writer_lock
    from sga.index.cli import main

    a, r = retrieval_checkpoints("cosine", shared=True)
    rng = np.random.default_rng(0)

    def write(folder: str, name: str) -> None:
        write_chairs(tmp_path / folder / name / "topology_map.json", rng)

    sizes = {"base": 3, "one": 4, "two": 5}
    for part, n in sizes.items():
        for i in range(n):
            write(part, f"{part}{i}")
    common = ["--align-ckpt", str(a), "--retrieval-ckpt", str(r)]
    ix = str(tmp_path / "ix")
    main(["build", *common, "--out", ix, str(tmp_path / "base")])
    cmd = [sys.executable, "-m", "sga.index", "build", *common, "--out", ix, "--add"]
    # both runs start while the index is locked (as by a third writer), so both
    # are past their start-up when it is released: without the lock around
    # load-extend-save, both would extend the 3-scene index and one would lose
    logs = [tmp_path / f"{part}.log" for part in ("one", "two")]
    with contextlib.ExitStack() as stack, writer_lock(ix):
        procs = [
            subprocess.Popen(
                [*cmd, str(tmp_path / part)],
                stdout=subprocess.DEVNULL,
                stderr=stack.enter_context(log.open("w")),
                env={**os.environ, "OMP_NUM_THREADS": "1"},
            )
            for part, log in zip(("one", "two"), logs)
        ]
        deadline = time.monotonic() + 300
        while not all("waiting for another process" in g.read_text() for g in logs):
            assert time.monotonic() < deadline, [g.read_text()[-500:] for g in logs]
            assert all(p.poll() is None for p in procs), [g.read_text() for g in logs]
            time.sleep(0.2)
    for p, log in zip(procs, logs):
        assert p.wait(timeout=300) == 0, log.read_text()[-2000:]
    idx = SceneIndex.load(ix)
    names = idx.names_of(range(len(idx)))
    assert sorted(names) == sorted(
        f"{k}{i}" for k, n in sizes.items() for i in range(n)
    )
    # and without --add or --overwrite an existing index is refused
    with pytest.raises(SystemExit) as e:
        main(["build", *common, "--out", ix, str(tmp_path / "one")])
    assert e.value.code == 2
