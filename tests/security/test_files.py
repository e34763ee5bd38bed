"""Scene-graph JSON, meta data, cache conversion and generation: a crafted or
careless file is a DataError naming file and field (exit 2 from the commands),
never a traceback, a silent coercion or a half-written leftover."""

from __future__ import annotations

import copy
import json
import os
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from _limits import run_limited

from sga.data.errors import DataError
from sga.data.io import read_meta_data, read_topology_map


def _node(i: int, x: float = 0.0) -> dict:
    return {
        "id": str(i),
        "position": [x + i, 0.5 * i, 1.0],
        "name": "chair" if i % 2 else "table",
        "visual_embedding": [float((i + j) % 5) for j in range(8)],
        "text_embedding": [float((i * j) % 3) for j in range(6)],
        "shape": {
            "length": 1.0,
            "width": 0.5,
            "height": 0.8,
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def _map(n: int = 4) -> dict:
    edges = {
        f"{i}-{i + 1}": {
            "source_id": str(i),
            "target_id": str(i + 1),
            "distance": 1.1,
            "direction": [1.0, 0.0, 0.0],
            "description": "next to",
        }
        for i in range(n - 1)
    }
    return {
        "object_nodes": {"nodes": {str(i): _node(i) for i in range(n)}},
        "free_space_nodes": {"nodes": {}},
        "edge_hypotheses": {"default_hypothesis": {"edges": edges, "id": "d"}},
    }


def _set(doc: dict, path: list, value) -> dict:
    doc = copy.deepcopy(doc)
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


NODE = ["object_nodes", "nodes", "1"]
EDGES = ["edge_hypotheses", "default_hypothesis", "edges"]
BAD_MAPS = {  # name -> (raw JSON text, field the error names)
    "edges as a list": (
        json.dumps(
            _set(_map(), ["edge_hypotheses", "default_hypothesis", "edges"], [])
        ),
        "edges",
    ),
    "edge_hypotheses as a list": (
        json.dumps(_set(_map(), ["edge_hypotheses"], [1, 2])),
        "edge_hypotheses",
    ),
    "nodes as a list": (
        json.dumps(_set(_map(), ["object_nodes", "nodes"], [])),
        "nodes",
    ),
    "an edge as a string": (
        json.dumps(
            _set(_map(), ["edge_hypotheses", "default_hypothesis", "edges", "0-1"], "x")
        ),
        "edges",
    ),
    "deeply nested value": (
        json.dumps(_set(_map(), [*NODE, "name"], "x"))[:-1]
        + ', "deep": '
        + "[" * 100_000
        + "]" * 100_000
        + "}",
        None,
    ),
    "400-digit coordinate": (
        json.dumps(_map()).replace('"position": [1.0', '"position": [' + "9" * 400, 1),
        "position",
    ),
    "5000-digit coordinate": (
        json.dumps(_map()).replace('"position": [1.0', '"position": [' + "9" * 5000, 1),
        None,
    ),
    "coordinate as a string": (
        json.dumps(_set(_map(), [*NODE, "position"], ["1.0", 0.0, 0.0])),
        "position",
    ),
    "coordinate as a boolean": (
        json.dumps(_set(_map(), [*NODE, "position"], [True, 0.0, 0.0])),
        "position",
    ),
    "size as a string": (
        json.dumps(_set(_map(), [*NODE, "shape", "length"], "1")),
        "shape",
    ),
    "NaN token": (
        json.dumps(_map()).replace('"length": 1.0', '"length": NaN', 1),
        None,
    ),
    "duplicate node ids": (
        json.dumps(_map()).replace('"2": {"id": "2"', '"1": {"id": "1"', 1),
        "1",
    ),
    "id of the wrong type": (json.dumps(_set(_map(), [*NODE, "id"], [1])), "id"),
    "name of the wrong type": (json.dumps(_set(_map(), [*NODE, "name"], 3.5)), "name"),
    "orientation as a list": (
        json.dumps(_set(_map(), [*NODE, "shape", "orientation"], [0, 0, 0, 1])),
        "orientation",
    ),
    "not UTF-8": ("\udcff", None),
    "root is a list": ("[1, 2]", "(root)"),
}


@pytest.mark.parametrize("name", sorted(BAD_MAPS))
def test_bad_topology_maps_are_data_errors_naming_the_field(tmp_path, name):
    text, field = BAD_MAPS[name]
    p = tmp_path / "map.json"
    p.write_bytes(text.encode("utf-8", "surrogateescape"))
    with pytest.raises(DataError) as e:
        read_topology_map(p)
    assert e.value.path == str(p)
    if field is not None:
        assert field in (e.value.field or "") or field in str(e.value), str(e.value)


def test_the_strict_reader_still_reads_valid_maps(tmp_path):
    p = tmp_path / "map.json"
    p.write_text(json.dumps(_map(5)))
    g = read_topology_map(p)
    assert g.num_nodes == 5 and g.edge_index.shape == (2, 4)
    assert g.pos[1].tolist() == [1.0, 0.5, 1.0]


def test_align_exits_2_with_a_message_for_every_bad_map_and_an_empty_graph(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_map()))
    maps = {}
    for i, (name, (text, _)) in enumerate(sorted(BAD_MAPS.items())):
        p = tmp_path / f"bad{i}.json"
        p.write_bytes(text.encode("utf-8", "surrogateescape"))
        maps[name] = str(p)
    empty = _map()
    empty["object_nodes"]["nodes"] = {}
    empty["edge_hypotheses"] = {}
    (tmp_path / "empty.json").write_text(json.dumps(empty))
    maps["empty graph"] = str(tmp_path / "empty.json")
    code = [
        "from sga.align import main",
        "def code(argv):",
        "    try:",
        "        return main(argv)",
        "    except SystemExit as e:",
        "        return e.code",
        "codes = {}",
        *(
            f"codes[{name!r}] = code([{path!r}, {str(good)!r}, '--zero-shot', "
            f"'--keep-text', '--out', {str(tmp_path / 'o.json')!r}])"
            for name, path in maps.items()
        ),
        "print(codes)",
    ]
    r = run_limited(["-c", "\n".join(code)])
    assert r.returncode == 0, r.stderr[-3000:]
    codes = eval(r.stdout.strip().splitlines()[-1])  # a dict literal we printed
    assert codes == {name: 2 for name in maps}, codes
    assert "Traceback" not in r.stderr
    assert "has no object nodes" in r.stderr and "None-d" not in r.stderr
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize(
    "raw, msg",
    [
        (b'{"scale": "2.0"}', "positive number"),
        (b'{"scale": true}', "positive number"),
        (b'{"scale": -1}', "positive number"),
        (b'{"scale": 1e999}', "positive number"),
        (b'{"x": [0, "9"], "y": [0, 1], "z": [0, 1]}', "ranges"),
        (b'{"x": 5, "y": [0, 1], "z": [0, 1]}', "ranges"),
        (b"[1, 2]", "JSON object"),
        (b'{"scale": 2}\xff\xfe', "UTF-8"),
        (b'{"scale": 2, "scale": 3}', "duplicate"),
    ],
)
def test_bad_meta_data_is_a_data_error(tmp_path, raw, msg):
    (tmp_path / "meta_data").mkdir()
    (tmp_path / "meta_data" / "meta_data.json").write_bytes(raw)
    with pytest.raises(DataError, match=msg) as e:
        read_meta_data(tmp_path)
    assert "meta_data.json" in str(e.value)


def test_a_keypoint_times_the_scale_beyond_float32_is_refused(tmp_path):
    """Finite in the file, inf once scaled to metres: refused at conversion."""
    from sga.data.cache import SourceFile, convert_file

    rng = np.random.default_rng(0)
    s = {"matches0": np.array([0, 1, -1])}
    for side, n in (("0", 3), ("1", 5)):
        s[f"keypoints{side}"] = rng.random((n, 3))
        s[f"descriptors{side}"] = rng.random((n, 8))
        s[f"text_embedding{side}"] = rng.random((n, 4)).astype(np.float32)
        s[f"bbox{side}"] = rng.random((n, 3))
    s["keypoints0"][0, 0] = 1e37
    src = tmp_path / "data_list_self_matching_0_0.pkl"
    src.write_bytes(pickle.dumps([s]))
    with pytest.raises(DataError, match="float32 range") as e:
        convert_file(SourceFile(src, "f2s", "self"), tmp_path / "shard", 100.0, 4, 3.0)
    assert e.value.field == "keypoints0" and e.value.sample == 0
    assert not (tmp_path / "shard").exists()


def test_temporaries_are_removed_by_the_lock_holder_not_by_pid(tmp_path, monkeypatch):
    """A temporary folder of a writer is removed only by the next holder of its
    target's lock, whatever PID its name carries (a writer in another container
    may have ours); while another process holds the lock, nothing is touched and
    the second writer gives up with a clear error after its timeout."""
    import sga.data.durable as durable
    from sga.data.synth import generate

    out = tmp_path / "ds"
    stale = tmp_path / f".ds.tmp-{os.getpid()}"  # "our" PID: not a reason to keep
    (stale / "pkl").mkdir(parents=True)
    (stale / "pkl" / "part.pkl").write_bytes(b"x" * 1000)
    one = tmp_path / ".ds.tmp-1"  # PID 1, alive in every container
    one.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from filelock import FileLock
            lock = FileLock({str(durable.lock_path(out))!r})
            lock.acquire()
            print("held", flush=True)
            time.sleep(60)
        """)],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        monkeypatch.setattr(durable, "LOCK_TIMEOUT", 0.5)
        with pytest.raises(DataError, match="another process is writing it"):
            generate(out, preset="tiny", progress=False)
        assert stale.exists() and one.exists()  # the holder's, perhaps: kept
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    out.mkdir()
    (out / "other.txt").write_text("another dataset")
    with pytest.raises(FileExistsError):
        generate(out, preset="tiny", progress=False)
    assert not stale.exists() and not one.exists()


def test_generating_over_another_dataset_is_a_one_line_error(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "something.txt").write_text("mine")
    r = run_limited(
        ["-m", "sga.data.synth", "--out", str(out), "--preset", "tiny", "--no-progress"]
    )
    assert r.returncode == 2
    assert "holds another dataset" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert (out / "something.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == [".ds.lock", "ds"]  # the lock stays
