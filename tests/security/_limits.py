"""Memory-limited subprocesses for the trust-boundary tests: a payload that
allocates, crashes or executes cannot take the test run with it."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import textwrap
from pathlib import Path

# importing sga and torch takes ~0.65 GB of address space; 3 GB leaves room for
# real work while a payload that allocates gigabytes fails inside the limit
ADDRESS_SPACE_LIMIT = 3 << 30


def _limit() -> None:  # runs in the child before exec
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT, ADDRESS_SPACE_LIMIT))


def run_limited(
    args: list[str], cwd: Path | None = None, timeout: float = 300, **env: str
) -> subprocess.CompletedProcess:
    """Run `python ARGS` under the address-space limit; returns the result."""
    return subprocess.run(
        [sys.executable, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_limit,
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
    )


def run_code(code: str, timeout: float = 300) -> dict:
    """Run a Python snippet under the limit; it prints one JSON line at the end,
    which is returned. A signal or a non-zero exit fails the test."""
    r = run_limited(["-c", textwrap.dedent(code)], timeout=timeout)
    assert r.returncode == 0, (
        f"exit {r.returncode}\n{r.stdout[-2000:]}{r.stderr[-4000:]}"
    )
    return json.loads(r.stdout.strip().splitlines()[-1])
