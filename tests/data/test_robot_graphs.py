"""Robot scene graphs read with their meaning: the shared Hydra DSGs (label spaces,
the file spark-dsg refuses, layers), the Matterport3D house, label-space files,
and the Spark-DSG form written back."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
import torch

from sga.data.errors import DataError, DataWarning
from sga.data.io import (
    dsg_json_graph,
    read_house,
    read_json,
    read_labelspace,
    read_scene_graph,
    write_scene_graph,
)
from sga.data.io.labelspace import label_text

SYMBOL = re.compile(r"^[A-Za-z]\(\d+\)$")
APT = "uhumans2_apartment_label_space.yaml"
MP = "mpcat40_label_space.yaml"
FILES = [  # (graph, label space, objects)
    ("apartment_dsg.json", APT, 7),
    ("apartment_igx_dsg.json", APT, 27),
    ("x8F5xyUWy9e_0_gt_partial_dsg_1447.json", MP, 65),
]


def _read(path, *args, **kwargs):
    """read_scene_graph, the DataWarnings it gives as a list of strings."""
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always", DataWarning)
        g = read_scene_graph(path, *args, **kwargs)
    return g, [str(w.message) for w in got if issubclass(w.category, DataWarning)]


@pytest.mark.parametrize(("name", "space", "n"), FILES)
def test_every_hydra_file_reads_with_its_label_names(hydra, name, space, n):
    g, _ = _read(hydra / name, hydra / space)
    names = dict(read_labelspace(hydra / space).names)
    assert g.num_nodes == n
    assert not any(SYMBOL.match(x) for x in g.names)  # O(11) is a symbol
    assert g.names == [label_text(names[k]) for k in g.meta["semantic_labels"]]
    assert all(SYMBOL.match(i) for i in g.ids)  # the ids are the symbols
    assert g.meta["upright"] and g.size.shape == (n, 3) and (g.size > 0).all()


def test_without_a_label_space_the_reader_says_the_names_are_unknown(hydra):
    g, said = _read(hydra / "apartment_dsg.json")
    assert g.names[0] == f"label {g.meta['semantic_labels'][0]}"
    assert len(said) == 1 and "7 of 7 nodes" in said[0] and "--labelspace" in said[0]


def test_the_file_spark_dsg_refuses_is_read_with_its_dangling_edges_counted(hydra):
    g, said = _read(hydra / "apartment_igx_dsg.json", hydra / APT)
    assert g.num_nodes == 27
    assert any("spark-dsg refuses" in s for s in said)
    assert any("skipped 6 edges to nodes the file does not hold" in s for s in said)


def test_the_json_reader_equals_spark_dsg_on_a_file_both_read(hydra):
    pytest.importorskip("spark_dsg", reason="spark-dsg not installed")
    path = hydra / "x8F5xyUWy9e_0_gt_partial_dsg_1447.json"
    space = read_labelspace(hydra / MP)
    a, _ = _read(path, space)
    b = dsg_json_graph(read_json(path, max_bytes=1 << 28), path, space)
    assert a.ids == b.ids and a.names == b.names
    assert a.meta["semantic_labels"] == b.meta["semantic_labels"]
    for f in ("pos", "size", "rot"):
        torch.testing.assert_close(getattr(a, f), getattr(b, f), atol=1e-5, rtol=0)


def test_hydra_json_reads_without_spark_dsg(hydra, without_spark_dsg):
    g, said = _read(hydra / "apartment_dsg.json", hydra / APT)
    assert g.num_nodes == 7 and not said


def test_context_layers_are_read_when_asked(hydra):
    g, _ = _read(hydra / "apartment_dsg.json", hydra / APT, ("objects", "rooms"))
    layers = g.meta["node_layers"]
    assert layers.count(2) == 7 and layers.count(4) == 1
    assert g.names[layers.index(4)] == "room"
    with pytest.raises(ValueError, match="choose from"):
        read_scene_graph(hydra / "apartment_dsg.json", layers=("furniture",))


def test_the_house_reads_in_both_vocabularies_in_the_dsg_frame(hydra):
    with pytest.warns(DataWarning, match="1 objects without a category"):
        h40 = read_house(hydra / "x8F5xyUWy9e.house")
    with pytest.warns(DataWarning):
        raw = read_house(hydra / "x8F5xyUWy9e.house", "raw")
    assert h40.ids == raw.ids and h40.num_nodes > 100
    assert h40.meta["semantic_labels"] == raw.meta["semantic_labels"]
    assert {"bath cabinet", "coffee table", "lounge chair"} <= set(raw.names)
    assert not {"wall", "floor", "ceiling"} & set(h40.names)
    # the README's frame: x_house = Rz(+90 deg) x_dsg, centres agree to ~0.2 m
    dsg, _ = _read(hydra / FILES[2][0], hydra / MP)
    p = dsg.pos.double().numpy() @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]).T
    same = np.equal.outer(dsg.meta["semantic_labels"], h40.meta["semantic_labels"])
    d = np.linalg.norm(p[:, None] - h40.pos.double().numpy()[None], axis=-1)
    nearest = np.where(same, d, np.inf).min(1)
    assert np.median(nearest[np.isfinite(nearest)]) < 0.35
    # a label space's object_labels choose the classes
    with pytest.warns(DataWarning):
        chosen = read_house(
            hydra / "x8F5xyUWy9e.house", labelspace=read_labelspace(hydra / MP)
        )
    keep = read_labelspace(hydra / MP).object_labels
    assert set(chosen.meta["semantic_labels"]) <= keep < set(range(42))


@pytest.mark.parametrize(
    ("suffix", "text"),
    [
        (
            ".yaml",
            "label_names:\n  - {label: 3, name: chair}\n"
            "  - {label: 5, name: chest_of_drawers}\n",
        ),
        (".json", '{"3": "chair", "5": "chest_of_drawers"}'),
        (".json", '[[3, "chair"], [5, "chest_of_drawers"]]'),
        (".csv", "id,name\n3,chair\n5,chest_of_drawers\n"),
    ],
)
def test_label_space_files(tmp_path, suffix, text):
    path = tmp_path / f"space{suffix}"
    path.write_text(text)
    s = read_labelspace(path)
    assert s.names == {3: "chair", 5: "chest_of_drawers"}
    assert s.name(5) == "chest of drawers" and s.name(4) is None


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('{"x": "chair"}', "(root)[0]"),
        ('[[3, "chair"], [3, "table"]]', "(root)[1]"),
        ('{"3": ""}', "(root)[0]"),
        ('"chair"', "label_names"),
        ("{}", "label_names"),
    ],
)
def test_bad_label_spaces_name_the_file_and_field(tmp_path, text, field):
    path = tmp_path / "space.json"
    path.write_text(text)
    with pytest.raises(DataError) as e:
        read_labelspace(path)
    assert e.value.path == str(path) and e.value.field == field


def test_a_malformed_object_node_is_skipped_and_counted(hydra, tmp_path):
    doc = read_json(hydra / "apartment_dsg.json", max_bytes=1 << 28)
    objects = [
        n for n in doc["nodes"] if n["attributes"]["type"] == "ObjectNodeAttributes"
    ]
    objects[0]["attributes"]["position"] = [1.0, 2.0]
    objects[1]["attributes"]["bounding_box"] = "box"
    doc["edges"].append({"source": objects[2]["id"], "target": 12345})
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(doc))
    g, said = _read(path, hydra / APT)
    assert g.num_nodes == 5
    assert len(said) == 2  # spark-dsg refuses it; one count of what was skipped
    assert "2 malformed nodes" in said[1] and "1 edges to nodes" in said[1]
    assert "'position'" in said[1] and "'bounding_box'" in said[1]


def test_the_label_space_of_the_file_metadata_names_the_labels(hydra, tmp_path):
    pytest.importorskip("spark_dsg", reason="spark-dsg not installed")
    g, _ = _read(hydra / "apartment_dsg.json", hydra / APT)
    for suffix in (".json", ".sparkdsg"):
        out = tmp_path / f"with_space{suffix}"
        write_scene_graph(g, out, "spark_dsg", labelspace=read_labelspace(hydra / APT))
        back, said = _read(out)  # no --labelspace: the file's own names them
        assert back.names == g.names and not said
        assert back.meta["semantic_labels"] == g.meta["semantic_labels"]
        assert back.meta["labelspace"].endswith("(metadata)")
