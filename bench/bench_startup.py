"""Start-up of the commands a robot or a shell calls one at a time: the wall time of
``--help`` (no model stack may load) and of one zero-shot ``sga.align`` of two
graphs of about 50 nodes (the shared scan's topology map against itself moved by
a yaw), each in a fresh interpreter; the median of `--repeats` runs.

Run: ``python bench/bench_startup.py [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402

MAP = (
    Path(__file__).resolve().parents[2]
    / "shared/data/scannet-sg/scene0000_00/topology_map.json"
)


def wall(args: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([sys.executable, *args], check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    rows = []
    for cmd in ("sga.align", "sga.relocalize", "sga.index"):
        s = wall(["-m", cmd, "--help"], a.repeats)
        rows.append({"what": f"python -m {cmd} --help", "wall_s": round(s, 3)})
        print(rows[-1], flush=True)
    if MAP.is_file():
        import numpy as np

        from sga.data.io import read_topology_map, write_topology_map
        from sga.geometry.rigid import random_yaw_motion

        g = read_topology_map(MAP)
        with tempfile.TemporaryDirectory() as d:
            a_path, out = Path(d) / "a.json", Path(d) / "r.json"
            write_topology_map(
                g.transform(random_yaw_motion(np.random.default_rng(0))), a_path
            )
            args = ["-m", "sga.align", str(a_path), str(MAP), "--out", str(out)]
            s = wall(args, a.repeats)
        what = f"python -m sga.align, zero-shot, {g.num_nodes} vs {g.num_nodes} nodes"
        rows.append({"what": what, "wall_s": round(s, 3)})
        print(rows[-1], flush=True)
    else:
        print(f"skipped the alignment: {MAP} is missing (the shared data)")
    save(
        "startup",
        rows,
        "python bench/bench_startup.py " + " ".join(argv or sys.argv[1:]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
