"""Shared fixtures: paths to the real data in ../shared/data (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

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


@pytest.fixture(scope="session")
def real_topology_map() -> Path:
    """The real ScanNet-SG scene graph scene0000_00/topology_map.json."""
    return _need(SHARED_DATA / "scannet-sg" / "scene0000_00" / "topology_map.json")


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
