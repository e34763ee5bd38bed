"""`make bench`: run every bench/bench_*.py in turn, then write
docs/benchmark-results.md (`python bench/run_all.py --render`: only write it).

Each script writes `bench/results/<topic>.json` (machine, command, rows); this
file only runs them one after another (so they do not compete for the cores) and
renders the JSON files as Markdown tables.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = ROOT / "docs" / "benchmark-results.md"  # the generated page of the docs
# scripts that train models: run only when named (`python bench/run_all.py modality`)
OPT_IN = {
    "bench_modality.py": "trains two demo models per seed, ~45 min per seed",
    "bench_variants.py": "trains two demo variants per seed; needs a comparison name",
    "bench_synth_paper.py": "generates the paper-size synthetic set, ~30 min",
    "bench_seeds.py": "trains the demo recipe on 3 seeds, ~15 min per seed",
    "bench_mcf_analysis.py": "needs --ckpt CKPT (a trained checkpoint)",
}


def fmt(v: object) -> str:
    """Numbers to 3 significant decimals, the rest as text."""
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def render(doc: dict) -> str:
    """One result file as a Markdown section."""
    rows = doc.get("rows") or doc.get("results") or []
    m = doc.get("machine", {})
    lines = [
        f"## {doc.get('topic', '?')}",
        "",
        f"command: `{doc.get('command', '?')}`  ",
        f"machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores, torch "
        f"{m.get('torch', '?')}, {m.get('threads', '?')} thread(s)"
        + (f", GPU {m['cuda']}" if m.get("cuda") else "")
        + (f"; bf16: {m['bf16']}" if m.get("bf16") else "; bf16 support not recorded"),
        "",
    ]
    if rows and isinstance(rows[0], dict):
        keys = list(dict.fromkeys(k for r in rows for k in r))
        lines += ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        lines += [
            "| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows
        ]
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """Run the scripts (or only those named in argv) and write the results page."""
    scripts = sorted(HERE.glob("bench_*.py"))
    if argv == ["--render"]:  # only write the results page from the result files
        scripts = []
    elif argv:
        scripts = [s for s in scripts if any(a in s.name for a in argv)]
    else:
        for s in [s for s in scripts if s.name in OPT_IN]:
            print(f"== {s.name}: skipped ({OPT_IN[s.name]}); run it by name")
            scripts.remove(s)
    failed = []
    for s in scripts:
        print(f"== {s.name}", flush=True)
        t = time.perf_counter()
        # relative to the root (its cwd): the commands the scripts record are too
        r = subprocess.run([sys.executable, str(s.relative_to(ROOT))], cwd=ROOT)
        print(f"   {time.perf_counter() - t:.0f} s, exit {r.returncode}", flush=True)
        if r.returncode:
            failed.append(s.name)
    docs = [
        json.loads(p.read_text()) for p in sorted((HERE / "results").glob("*.json"))
    ]
    text = [
        "# Benchmark results (generated)",
        "",
        "Written by `make bench` (`python bench/run_all.py`) from "
        "`bench/results/*.json`; timings are medians of repeated runs, quality numbers "
        "say their trials and seeds.",
        "",
    ] + [render(d) for d in docs]
    # a command line names files relative to the repository, never a machine's path
    RESULTS.write_text("\n".join(text).replace(f"{ROOT}/", ""))
    print(f"wrote {RESULTS}" + (f"; failed: {failed}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
