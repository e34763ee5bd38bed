"""Checkpoints never choose what code runs; a config that does not fit its
weights is a clear error (CheckpointError / exit 2), never a traceback."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from _limits import run_limited

from sga.checkpoint import FORMAT_KEY, FORMAT_VERSION, CheckpointError, read_checkpoint
from sga.data.errors import DataError
from sga.pipelines.aligner import Aligner

REPO = Path(__file__).resolve().parents[2]
REAL_MAP = REPO.parent / "shared" / "data" / "scannet-sg" / "scene0000_00"
REAL_MAP = REAL_MAP / "topology_map.json"


@pytest.fixture
def ckpt(tiny_checkpoint) -> dict:
    """A valid tiny checkpoint, loaded (plain data)."""
    return torch.load(tiny_checkpoint(), weights_only=True)


def _save(tmp_path: Path, doc: dict, name: str = "bad.ckpt") -> Path:
    p = tmp_path / name
    torch.save(doc, p)
    return p


def test_os_system_in_the_model_config_is_refused_before_import(ckpt, tmp_path):
    sentinel = tmp_path / "RAN"
    doc = copy.deepcopy(ckpt)
    doc["sga_model_config"]["encoder"] = {
        "class_path": "os.system",
        "init_args": {"command": f"touch {sentinel}"},
    }
    path = _save(tmp_path, doc)
    with pytest.raises(CheckpointError, match="os.system") as e:
        Aligner.load(path)
    assert e.value.path == str(path) and "encoder" in e.value.field
    assert not sentinel.exists()


@pytest.mark.parametrize(
    "key", ["sga_model_config", "hyper_parameters", "datamodule_hyper_parameters"]
)
def test_a_class_path_anywhere_in_the_stored_configs_is_refused(ckpt, tmp_path, key):
    doc = copy.deepcopy(ckpt)
    doc.setdefault(key, {})["nested"] = [{"x": {"class_path": "numpy.f2py.main"}}]
    with pytest.raises(CheckpointError, match="numpy.f2py.main"):
        read_checkpoint(_save(tmp_path, doc))


def test_instantiator_outside_lightnings_is_refused(ckpt, tmp_path):
    doc = copy.deepcopy(ckpt)
    doc["hyper_parameters"] = {"_instantiator": "os.system"}
    with pytest.raises(CheckpointError, match="instantiator"):
        read_checkpoint(_save(tmp_path, doc))


def test_sga_fit_test_refuses_a_hostile_checkpoint_with_exit_2(
    ckpt, tmp_path, evil_module, sentinel
):
    """LightningCLI would import the `_class_path` of hyper_parameters."""
    doc = copy.deepcopy(ckpt)
    doc["hyper_parameters"] = {"_class_path": "evil_payload.Evil"}
    path = _save(tmp_path, doc)
    r = run_limited(
        ["-m", "sga.fit", "test", "--config", "demo.yaml", f"--ckpt_path={path}"],
        cwd=REPO,
        PYTHONPATH=str(evil_module),
        SGA_CACHE_DIR=str(tmp_path / "cache"),
    )
    assert r.returncode == 2, r.stderr[-3000:]
    assert "evil_payload.Evil" in r.stderr and "Traceback" not in r.stderr
    assert not sentinel.exists()


def test_load_from_checkpoint_checks_first(
    ckpt, tmp_path, evil_module, sentinel, monkeypatch
):
    from sga.lit import AlignmentModule

    monkeypatch.syspath_prepend(str(evil_module))
    doc = copy.deepcopy(ckpt)
    doc["hyper_parameters"] = {
        "encoder": {"class_path": "evil_payload.Evil"},
        "_instantiator": "lightning.pytorch.cli.instantiate_module",
    }
    with pytest.raises(CheckpointError, match="evil_payload.Evil"):
        AlignmentModule.load_from_checkpoint(_save(tmp_path, doc))
    assert not sentinel.exists()


def test_retrieval_loader_refuses_foreign_class_paths(ckpt, tmp_path):
    from sga.pipelines.retrieval_eval import load_retrieval_model

    doc = copy.deepcopy(ckpt)
    doc["sga_retrieval_config"] = {
        "encoder": {"class_path": "subprocess.Popen", "init_args": {"args": "true"}},
        "embedding": {"class_path": "sga.models.SceneEmbedding"},
    }
    with pytest.raises(CheckpointError, match="subprocess.Popen"):
        load_retrieval_model(_save(tmp_path, doc))


def _width(doc: dict) -> None:
    doc["sga_model_config"]["encoder"]["init_args"]["width"] = 48


def _feature_dim(doc: dict) -> None:
    doc["sga_model_config"]["data"]["vl_dim"] = 128


def _swap_matcher(doc: dict) -> None:
    doc["sga_model_config"]["matcher"] = {"class_path": "sga.models.CosineMatcher"}


def _no_state(doc: dict) -> None:
    del doc["state_dict"]


def _tensor_for_dict(doc: dict) -> None:
    doc["sga_model_config"]["encoder"] = torch.zeros(3)


def _bad_arg(doc: dict) -> None:
    doc["sga_model_config"]["encoder"]["init_args"]["no_such_arg"] = 1


def _string_dim(doc: dict) -> None:
    doc["sga_model_config"]["data"]["vl_dim"] = "256"


def _state_not_tensors(doc: dict) -> None:
    doc["state_dict"] = {"model.x": [1, 2]}


def _newer_format(doc: dict) -> None:
    doc[FORMAT_KEY] = FORMAT_VERSION + 1


def _not_a_dict(doc: dict) -> None:
    doc.clear()
    doc["sga_model_config"] = [1, 2, 3]


MISMATCHES = {
    "other width": (_width, "state_dict"),
    "other feature dimension": (_feature_dim, "state_dict"),
    "swapped matcher class": (_swap_matcher, "state_dict"),
    "missing state_dict": (_no_state, "state_dict"),
    "tensor where a dict belongs": (_tensor_for_dict, "encoder"),
    "unknown argument": (_bad_arg, "encoder"),
    "string where a number belongs": (_string_dim, "vl_dim"),
    "state_dict of lists": (_state_not_tensors, "state_dict"),
    "newer format": (_newer_format, FORMAT_KEY),
    "config of the wrong type": (_not_a_dict, "sga_model_config"),
}


@pytest.mark.parametrize("name", sorted(MISMATCHES))
def test_config_that_does_not_fit_is_a_clear_error(ckpt, tmp_path, name):
    mutate, field = MISMATCHES[name]
    doc = copy.deepcopy(ckpt)
    mutate(doc)
    path = _save(tmp_path, doc)
    with pytest.raises(CheckpointError) as e:
        Aligner.load(path)
    assert isinstance(e.value, DataError)
    assert e.value.path == str(path)
    assert field in (e.value.field or ""), str(e.value)


def test_newer_format_says_which_version_is_needed(ckpt, tmp_path):
    doc = copy.deepcopy(ckpt)
    _newer_format(doc)
    with pytest.raises(CheckpointError, match=f"up to {FORMAT_VERSION}"):
        read_checkpoint(_save(tmp_path, doc))


def test_format_1_checkpoints_still_load(ckpt, tmp_path):
    doc = copy.deepcopy(ckpt)
    doc.pop(FORMAT_KEY, None)  # written before the stamp
    assert Aligner.load(_save(tmp_path, doc)).dims == (256, 384)


def test_align_cli_exits_2_without_traceback_on_every_mismatch(ckpt, tmp_path, capsys):
    from sga.align import main

    if not REAL_MAP.exists():
        pytest.skip(f"real data not available: {REAL_MAP} is missing")
    for i, name in enumerate(sorted(MISMATCHES)):
        doc = copy.deepcopy(ckpt)
        MISMATCHES[name][0](doc)
        path = _save(tmp_path, doc, f"m{i}.ckpt")
        out = tmp_path / f"o{i}.json"
        with pytest.raises(SystemExit) as exit_:
            main([str(REAL_MAP), str(REAL_MAP), "--ckpt", str(path), "--out", str(out)])
        code = exit_.value.code
        err = capsys.readouterr().err
        assert code == 2, name
        assert f"sga.align: error: file {path}" in err, (name, err)
        assert not out.exists()


@pytest.mark.parametrize(
    "version,stored,expected",
    [
        (None, None, "complement"),  # sga.fit before the stamp
        (3, None, "complement"),
        (3, "matchability", "matchability"),  # an explicit choice is kept
        (4, None, "matchability"),  # today's default
    ],
)
def test_lightglue3d_dustbins_follow_the_checkpoint_format(
    tiny_checkpoint, tmp_path, version, stored, expected
):
    """Checkpoints of format <= 3 were trained with complement dustbins: they are
    rebuilt with them, in every stored config that names LightGlue3D."""
    doc = torch.load(tiny_checkpoint(), weights_only=True)
    if version is not None:
        doc[FORMAT_KEY] = version
    if stored is not None:
        doc["sga_model_config"]["matcher"]["init_args"]["dustbins"] = stored
    bare = {"class_path": "sga.models.matchers.LightGlue3D"}  # no init_args
    doc["hyper_parameters"] = {"matcher": bare, "other": [dict(bare)]}
    path = _save(tmp_path, doc)
    assert Aligner.load(path).model.matcher.dustbins == expected
    hp = read_checkpoint(path)["hyper_parameters"]
    want = {"dustbins": "complement"} if (version or 1) < 4 else None
    for spec in (hp["matcher"], hp["other"][0]):
        assert spec.get("init_args") == want
