"""Peak memory of aligning two large scene graphs (zero-shot and with a checkpoint).

N: nodes per graph. Each case runs in a fresh process and reports the peak RSS
above the interpreter's baseline after imports (``ru_maxrss``, so the number is
the process's true peak). Run: ``python bench/bench_memory.py --nodes 10000``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
from pathlib import Path

CASE = textwrap.dedent(
    """
    import json, resource, sys, time
    import numpy as np, torch
    from sga.pipelines.align_graphs import align
    from sga.data.scene_graph import SceneGraph
    torch.set_num_threads(1)

    def graphs(n, seed=0):
        rng = np.random.default_rng(seed)
        side = np.sqrt(n / 0.5)  # about 0.5 objects per square metre
        pos = np.c_[rng.uniform(0, side, (n, 2)), rng.uniform(0, 3, n)]
        vl = rng.standard_normal((n, 256)).astype(np.float32)
        text = rng.standard_normal((n, 384)).astype(np.float32)
        size = rng.uniform(0.2, 2.0, (n, 3))
        ids = [str(i) for i in range(n)]
        g0 = SceneGraph(ids=ids, names=["chair"] * n, pos=pos, vl=vl, text=text,
                        size=size)
        noise = lambda x: x + 0.3 * rng.standard_normal(x.shape).astype(x.dtype)
        g1 = SceneGraph(ids=ids, names=["chair"] * n, pos=pos + [1.0, -2.0, 0.0],
                        vl=noise(vl), text=noise(text), size=size)
        return g0, g1

    n, ckpt = int(sys.argv[1]), sys.argv[2]
    g0, g1 = graphs(n)
    aligner = None
    if ckpt != "-":
        from sga.pipelines.aligner import Aligner
        aligner = Aligner.load(ckpt)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    res = align(g0, g1, aligner, keep_text=True)
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ok = int((res.matches0 == np.arange(n)).sum())
    print(json.dumps({"nodes": n, "seconds": dt, "baseline_mb": base / 1024,
                      "peak_above_baseline_mb": (peak - base) / 1024,
                      "correct_matches": ok, "verified": bool(res.verified)}))
    """
)


def _demo_checkpoint() -> str | None:
    """The newest `make demo` checkpoint, if there is one."""
    root = Path(__file__).resolve().parents[1] / "runs" / "demo"
    found = sorted(
        root.glob("version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime
    )
    return str(found[-1]) if found else None


def run(nodes: int, ckpt: str | None) -> dict:
    """One case in a fresh process; returns its JSON line."""
    r = subprocess.run(
        [sys.executable, "-c", CASE, str(nodes), ckpt or "-"],
        capture_output=True,
        text=True,
        env=None,
    )
    if r.returncode != 0:
        raise SystemExit(r.stderr[-3000:])
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["method"] = "zero-shot" if ckpt is None else f"checkpoint {ckpt}"
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--nodes", type=int, default=10_000)
    p.add_argument(
        "--ckpt",
        default=_demo_checkpoint(),
        help="also measure this checkpoint (default: make demo's, when present)",
    )
    p.add_argument("--zero-shot-only", action="store_true")
    p.add_argument(
        "--no-save", action="store_true", help="do not write bench/results/memory.json"
    )
    a = p.parse_args(argv)
    rows = [run(a.nodes, None)]
    if a.ckpt and not a.zero_shot_only:
        rows.append(run(a.nodes, a.ckpt))
    for r in rows:
        print(json.dumps(r))
    if not a.no_save:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from common import save

        save("memory", rows, "python bench/bench_memory.py " + " ".join(argv or []))
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
