"""The notebooks execute headless (nbclient), each in a fresh working folder."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="needs the dev extra (nbformat)")
nbclient = pytest.importorskip("nbclient", reason="needs the dev extra (nbclient)")
pytest.importorskip("ipykernel", reason="needs the dev extra (ipykernel)")

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    """One SGA_CACHE_DIR for all notebooks: the tiny synthetic set is made once."""
    return tmp_path_factory.mktemp("nb-cache")


def test_notebooks_are_generated_and_have_no_outputs(tmp_path):
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import make_notebooks
    finally:
        sys.path.pop(0)
    fresh = make_notebooks.main(tmp_path)
    assert [p.name for p in fresh] == [p.name for p in NOTEBOOKS]
    for p in fresh:  # committed notebooks = what the generator writes
        assert p.read_text() == (REPO / "notebooks" / p.name).read_text(), p.name
    for p in NOTEBOOKS:
        nb = nbformat.read(p, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None
                assert "def " not in cell.source and "class " not in cell.source


@pytest.mark.slow  # a Jupyter kernel each, 20-40 s on two cores
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, cache_dir, monkeypatch):
    monkeypatch.setenv("SGA_CACHE_DIR", str(cache_dir))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("WANDB_MODE", "offline")
    nb = nbformat.read(path, as_version=4)
    # kernel "python3" with argv "python": jupyter_client starts sys.executable
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=120,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    t0 = time.perf_counter()
    client.execute(cwd=str(tmp_path), env=dict(os.environ))
    assert time.perf_counter() - t0 < 120
    images = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
        if "image/png" in o.get("data", {})
    ]
    assert images, "the notebook drew no figure"
    errors = [
        o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"
    ]
    assert not errors
