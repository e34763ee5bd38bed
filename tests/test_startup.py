"""The import budget of the commands: ``--help`` and a zero-shot alignment load no
module they do not need (torch, PyG, torchmetrics, SBERT, transformers, open3d,
Lightning), pinned with ``python -X importtime``. The wall times are measured by
``bench/bench_startup.py``, not here."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("torch", "torch_geometric", "torchmetrics", "sentence_transformers")
HEAVY += ("transformers", "open3d", "lightning", "matplotlib")


def _imported(*args: str) -> set[str]:
    """Top-level names of the modules a fresh interpreter imports running `args`."""
    r = subprocess.run(
        [sys.executable, "-X", "importtime", *args],
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "HF_HUB_OFFLINE": "1"},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    names = set()
    for line in r.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


@pytest.mark.parametrize(
    "command", ["sga.align", "sga.index", "sga.relocalize", "sga.experiments"]
)
def test_help_loads_nothing_heavy(command):
    got = _imported("-m", command, "--help")
    assert "sga" in got and not got & set(HEAVY), sorted(got & set(HEAVY))


def test_a_zero_shot_alignment_loads_no_model_stack(real_topology_map, tmp_path):
    out = tmp_path / "r.json"
    m = str(real_topology_map)
    got = _imported("-m", "sga.align", m, m, "--out", str(out))
    assert "torch" in got  # scene graphs are torch tensors
    unwanted = set(HEAVY) - {"torch"}
    assert not got & unwanted, sorted(got & unwanted)
    assert out.is_file()
