"""Shared fixtures: paths to the real data in ../shared/data (skipped when absent)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path} is missing (see ../shared/data)")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared real data folder."""
    return _need(SHARED_DATA)


@pytest.fixture
def without_spark_dsg(monkeypatch):
    """`import spark_dsg` fails, as where the optional package is not installed."""
    import builtins

    real_import = builtins.__import__

    def no_spark(name, *args, **kwargs):
        if name == "spark_dsg":
            raise ImportError("No module named 'spark_dsg'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_spark)


@pytest.fixture(scope="session")
def hydra() -> Path:
    """The shared Hydra / Spark-DSG graphs, label spaces and the MP3D house."""
    return _need(SHARED_DATA / "hydra")


@pytest.fixture(scope="session")
def real_topology_map() -> Path:
    """The real ScanNet-SG scene graph scene0000_00/topology_map.json."""
    return _need(SHARED_DATA / "scannet-sg" / "scene0000_00" / "topology_map.json")


@pytest.fixture(scope="session")
def shared_build(tmp_path_factory) -> Path:
    """`python -m sga.build` of the two shared scans and their posed frames (flat
    `pkl/` layout), built once per test run; tests only read it."""
    scans = _need(SHARED_DATA / "scannet" / "scans" / "scene0000_01").parent
    _need(SHARED_DATA / "scannet" / "posed_images" / "scannet_infos.pkl")
    from sga.build import main

    out = tmp_path_factory.mktemp("shared_build") / "sg"
    main(["--scans", str(scans), "--out", str(out)])
    return out


@pytest.fixture(scope="session")
def shared_scan():
    """The shared scan scene0000_00 (:class:`sga.geometry.scannet.Scan`) and its
    instance names, loaded once per test run."""
    from sga.geometry.labels import instance_names
    from sga.geometry.scannet import load_scan

    scan = load_scan(_need(SHARED_DATA / "scannet" / "scans" / "scene0000_00"))
    return scan, instance_names(scan.instance_ids, scan.sem_labels)


@pytest.fixture(scope="session")
def shared_scan_01():
    """The second shared scan of the room, scene0000_01, and its instance names."""
    from sga.geometry.labels import instance_names
    from sga.geometry.scannet import load_scan

    scan = load_scan(_need(SHARED_DATA / "scannet" / "scans" / "scene0000_01"))
    return scan, instance_names(scan.instance_ids, scan.sem_labels)


@pytest.fixture(scope="session")
def pkl_example() -> Path:
    """The real-layout pickle examples."""
    return _need(SHARED_DATA / "scannet-sg" / "pkl_example")


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests run on a 2-core CI machine: keep torch to one thread per test."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def fake_sample(rng: np.random.Generator, n0: int, n1: int, m2o: bool = False) -> dict:
    match = np.full(n0, -1, dtype=np.int64)
    k = min(n0, n1)
    match[:k] = rng.choice(n1, size=k, replace=False)
    match[rng.random(n0) < 0.2] = -1
    if m2o and n0 >= 2:
        match[1] = match[0] = 0
    s = {
        "matches0": match,
        "frame_id": str(rng.integers(1000)),
        "frame_scene": "scene0001_00",
        "scene_graph_id": "scene0001_01",
    }
    for side, n in (("0", n0), ("1", n1)):
        s[f"keypoints{side}"] = rng.random((n, 3))
        s[f"descriptors{side}"] = rng.standard_normal((n, 16))
        s[f"text_embedding{side}"] = rng.standard_normal((n, 8)).astype(np.float32)
        s[f"bbox{side}"] = rng.random((n, 3)) * 0.1
    return s


def write_fake_dataset(root: Path, seed: int = 0, per_file: int = 20) -> Path:
    rng = np.random.default_rng(seed)
    (root / "meta_data").mkdir(parents=True)
    (root / "meta_data" / "meta_data.json").write_text(
        json.dumps(
            {"x": [-1.0, 9.0], "y": [0.0, 8.0], "z": [0.0, 3.0], "feature_dim": 16}
        )
    )
    for split, kinds in (
        ("training", ("self", "cross", "subscan")),
        ("validation", ("self", "cross", "subscan")),
        ("test", ("self", "cross", "subscan")),
    ):
        d = root / "pkl" / split
        d.mkdir(parents=True)
        for j, kind in enumerate(kinds):
            samples = []
            for _ in range(per_file):
                n0, n1 = (
                    (int(rng.integers(2, 8)), 15)
                    if kind != "subscan"
                    else (int(rng.integers(6, 15)), int(rng.integers(6, 15)))
                )
                s = fake_sample(rng, n0, min(n1, 15), m2o=kind != "subscan")
                if kind == "subscan":
                    s["overlap_ratio"] = float(rng.random())
                samples.append(s)
            # a scan graph shared by all pairs of a file, as in the release
            for s in samples[1:]:
                for k in ("keypoints1", "descriptors1", "text_embedding1", "bbox1"):
                    if kind != "subscan":
                        s[k] = samples[0][k]
            (d / f"data_list_{kind}_matching_{j}_0.pkl").write_bytes(
                pickle.dumps(samples)
            )
    return root


@pytest.fixture
def fake_root(tmp_path) -> Path:
    """A small random dataset in the released layout (16-d vl, 8-d text)."""
    return write_fake_dataset(tmp_path / "ds")


@pytest.fixture(scope="session")
def fake_root_shared(tmp_path_factory) -> Path:
    """`fake_root` built once per test run, for tests that only read it."""
    return write_fake_dataset(tmp_path_factory.mktemp("fake") / "ds")


def _write_tiny_checkpoint(
    path: Path, vl_dim: int = 256, text_dim: int = 384, **encoder: object
) -> Path:
    """An untrained, tiny model saved in sga.fit's checkpoint layout (no training);
    `encoder` adds encoder init_args (e.g. learn_missing=True)."""
    from sga.pipelines.aligner import Aligner

    cfg = {
        "encoder": {
            "class_path": "sga.models.DGSAEncoder",
            "init_args": {
                "heads": 2,
                "layers": 1,
                "width": 32,
                "out_dim": 32,
                **encoder,
            },  # fmt: skip
        },
        "matcher": {
            "class_path": "sga.models.LightGlue3D",
            "init_args": {"layers": 1, "heads": 2},
        },
        "allocators": {"mnn": {"threshold": 0.2}},
        "data": {"vl_dim": vl_dim, "text_dim": text_dim},
    }
    al = Aligner.from_model_config({"init_args": cfg}, cfg["data"])
    state = {f"model.{k}": v for k, v in al.model.state_dict().items()}
    torch.save({"state_dict": state, "sga_model_config": cfg}, path)
    return path


@pytest.fixture
def tiny_checkpoint(tmp_path):
    """`make(name, vl_dim=256, text_dim=384, **encoder_args)` -> path of a tiny
    untrained checkpoint."""

    def make(
        name: str = "tiny.ckpt", vl_dim: int = 256, text_dim: int = 384, **encoder
    ) -> Path:
        return _write_tiny_checkpoint(tmp_path / name, vl_dim, text_dim, **encoder)

    return make


def _write_retrieval_checkpoints(
    tmp: Path, matcher: str = "lightglue", shared: bool = False
) -> tuple[Path, Path]:
    """Hand-written (alignment, retrieval) checkpoints in the sga.fit format
    (untrained, width 16); `shared`: the retrieval encoder's weights are the
    alignment encoder's (as after ``init_from`` + ``freeze_encoder``)."""
    from sga.pipelines.aligner import Aligner
    from sga.pipelines.retrieval_eval import build_retrieval_model

    enc = {
        "class_path": "sga.models.DGSAEncoder",
        "init_args": {"heads": 2, "layers": 1, "width": 16, "out_dim": 16},
    }
    data = {"vl_dim": 256, "text_dim": 384, "k": 4, "max_dist": 3.0}
    matchers = {
        "lightglue": {
            "class_path": "sga.models.LightGlue3D",
            "init_args": {"layers": 1, "heads": 2},
        },
        "cosine": {"class_path": "sga.models.CosineMatcher"},
    }
    model_cfg = {
        "encoder": enc,
        "matcher": matchers[matcher],
        "mnn_threshold": 0.2,
        "data": data,
    }
    aligner = Aligner.from_model_config({"init_args": model_cfg}, data)
    a = tmp / f"align-{matcher}.ckpt"
    state = {f"model.{k}": v for k, v in aligner.model.state_dict().items()}
    torch.save({"state_dict": state, "sga_model_config": model_cfg}, a)
    r_cfg = {
        "encoder": enc,
        "embedding": {
            "class_path": "sga.models.SceneEmbedding",
            "init_args": {"dim": 16, "heads": 2, "layers": 1},
        },
        "data": data,
    }
    model = build_retrieval_model(r_cfg)
    if shared:
        model.encoder.load_state_dict(aligner.model.encoder.state_dict())
    r = tmp / f"retrieval-{matcher}.ckpt"
    state = {f"model.{k}": v for k, v in model.state_dict().items()}
    torch.save({"state_dict": state, "sga_retrieval_config": r_cfg}, r)
    return a, r


@pytest.fixture
def retrieval_checkpoints(tmp_path):
    """`make(matcher="lightglue", shared=False)` -> (alignment, retrieval) paths
    of tiny untrained checkpoints."""

    def make(matcher: str = "lightglue", shared: bool = False) -> tuple[Path, Path]:
        return _write_retrieval_checkpoints(tmp_path, matcher, shared)

    return make


@pytest.fixture
def onednn_calls(monkeypatch):
    """The calls of oneDNN's training products
    (``sga.nn.onednn._OneDNNLinear``), recorded in a list."""
    from sga.nn import linear as onednn

    calls: list[int] = []
    apply = onednn._OneDNNLinear.apply
    monkeypatch.setattr(
        onednn._OneDNNLinear, "apply", lambda *a: calls.append(1) or apply(*a)
    )
    return calls
