"""Fixtures of the trust-boundary tests (tests/security: the one test folder that
does not mirror a module; these cross modules)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def sentinel(tmp_path) -> Path:
    """A file that a payload would create if it ran; asserted absent."""
    return tmp_path / "PAYLOAD_RAN"


@pytest.fixture
def evil_module(tmp_path, sentinel) -> Path:
    """A folder holding `evil_payload.py`, which creates the sentinel when it is
    imported (what a class path in a checkpoint would do if sga imported it)."""
    d = tmp_path / "evil"
    d.mkdir()
    (d / "evil_payload.py").write_text(
        f"open({str(sentinel)!r}, 'w').write('ran')\n"
        "class Evil:\n    def __init__(self, **kw):\n        pass\n"
    )
    return d
