"""The label-embedding table: the synthetic generator embeds its labels without
SBERT when the table holds them; a crafted table is refused; SBERT and the table
agree."""

from __future__ import annotations

import numpy as np
import pytest

import sga.data.text as text
from sga.data.errors import DataError


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty string cache and a table at a temporary path."""
    monkeypatch.setattr(text, "_CACHE", {})
    monkeypatch.setattr(text, "TABLE", tmp_path / "label_text.npz")
    text._table.cache_clear()
    yield tmp_path / "label_text.npz"
    text._table.cache_clear()


def test_table_strings_need_no_sbert_and_agree_with_it(fresh, monkeypatch):
    strings = ["chair", "red chair", "table"]
    text.write_table(strings[:2], fresh)
    text.write_table(strings, fresh)  # extends, keeps the first two
    table = text.read_table(fresh)
    assert sorted(table) == sorted(strings)
    sbert = text.embed_texts(strings)  # before the patch: real SBERT, cached
    np.testing.assert_allclose(np.stack([table[s] for s in strings]), sbert, atol=1e-6)

    def no_sbert():
        raise ImportError("no SBERT here")

    monkeypatch.setattr(text, "_CACHE", {})
    monkeypatch.setattr(text, "_model", no_sbert)
    got = text.embed_texts(["table", "chair", "table"])  # the table alone
    assert got.shape == (3, 384) and np.array_equal(got[0], got[2])
    with pytest.raises(ImportError, match="no SBERT"):
        text.embed_texts(["sofa"])  # not in the table: SBERT would be needed


def test_the_synthetic_generator_runs_without_sbert(fresh, monkeypatch, tmp_path):
    from sga.data.synth import generate
    from sga.data.synth.presets import make_config
    from sga.data.synth.scenes import make_rooms

    strings = set().union(*(r.strings() for r in make_rooms(make_config("tiny"), 0)))
    text.write_table(strings, fresh)
    monkeypatch.setattr(text, "_CACHE", {})
    monkeypatch.setattr(text, "_model", lambda: pytest.fail("SBERT was loaded"))
    root = generate(tmp_path / "tiny", preset="tiny", progress=False)
    assert (root / "meta_data" / "generator.json").exists()


@pytest.mark.parametrize(
    "arrays,match",
    [
        (
            {"strings": np.array(["a"]), "vectors": np.zeros((1, 8), np.float32)},
            "expected strings",
        ),
        (
            {
                "strings": np.array(["a"]),
                "vectors": np.full((1, 384), np.nan, np.float32),
            },
            "unit norm",
        ),
        (
            {"strings": np.array([1.0]), "vectors": np.ones((1, 384), np.float32)},
            "expected strings",
        ),
        ({"vectors": np.ones((1, 384), np.float32)}, "not a label table"),
    ],
)
def test_a_malformed_table_names_the_file(fresh, arrays, match):
    np.savez(fresh, **arrays)
    with pytest.raises(DataError, match=match) as e:
        text.read_table(fresh)
    assert e.value.path == str(fresh)


def test_an_object_array_in_the_table_is_refused(fresh):
    arr = np.empty(1, dtype=object)
    arr[0] = "chair"
    np.savez(fresh, strings=arr, vectors=np.ones((1, 384), np.float32))
    with pytest.raises(DataError, match="not a label table"):
        text.read_table(fresh)
