"""The documentation site: `mkdocs build --strict` passes (no broken link, no
docstring griffe cannot read) and the API reference renders every public name
of sga's packages."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: API page -> the package whose `__all__` it renders
API_PAGES = {
    "sga": "sga",
    "data": "sga.data",
    "data-io": "sga.data.io",
    "data-cache": "sga.data.cache",
    "nn": "sga.nn",
    "models": "sga.models",
    "losses": "sga.losses",
    "allocators": "sga.allocators",
    "metrics": "sga.metrics",
    "geometry": "sga.geometry",
    "geometry-registration": "sga.geometry.registration",
    "scene-index": "sga.index",
    "lit": "sga.lit",
}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs")
    out = tmp_path_factory.mktemp("site")
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr[-4000:]
    yield out
    shutil.rmtree(out, ignore_errors=True)


def test_the_site_builds_strictly_with_every_page(site):
    for page in ("install", "data", "training", "evaluation", "user-tools"):
        assert (site / page / "index.html").is_file(), page
    for page in ("architecture", "benchmarks", "benchmark-results", "security"):
        assert (site / page / "index.html").is_file(), page
    # the security page is SECURITY.md itself, included
    first = (ROOT / "SECURITY.md").read_text().splitlines()[0].lstrip("# ").strip()
    assert first and first in (site / "security" / "index.html").read_text()


@pytest.mark.parametrize("page", sorted(API_PAGES))
def test_the_api_reference_renders_every_public_name(site, page):
    package = API_PAGES[page]
    module = importlib.import_module(package)
    html = (site / "api" / page / "index.html").read_text()
    missing = []
    for name in module.__all__:
        if name.startswith("__"):
            continue  # __version__
        obj = getattr(module, name)
        where = {f"{package}.{name}", f"{getattr(obj, '__module__', '')}.{name}"}
        if not any(f'id="{w}"' in html for w in where):
            missing.append(name)
    assert not missing, f"api/{page}.md does not render {missing}"
