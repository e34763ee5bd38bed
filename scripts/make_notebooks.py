"""Write the notebooks in notebooks/ without outputs: python scripts/make_notebooks.py

The notebooks only call sga; every piece of logic lives in sga modules (sga.report.viz,
sga.align, sga.data.stats, sga.evaluate). Regenerate them after editing this file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

OUT = Path(__file__).resolve().parents[1] / "notebooks"

SETUP = """\
%matplotlib inline
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
from IPython.display import Markdown, display"""

NOTEBOOKS: dict[str, list[tuple[str, str]]] = {
    "01_dataset_exploration.ipynb": [
        (
            "md",
            "# Dataset exploration\n\nStatistics of a ScanNet-SG layout (here the "
            "tiny synthetic set, generated once into `$SGA_CACHE_DIR`) beside the "
            "paper's numbers, and scene graphs in 3D. Point `root=` at a real "
            "ScanNet-SG download to explore that instead.",
        ),
        ("code", SETUP),
        (
            "code",
            """\
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.io import read_topology_map
from sga.data.stats import REAL_GRAPH, dataset_stats, to_markdown
from sga.report.viz import plot_dataset_statistics, plot_scene_graph

dm = ScanNetSGDataModule(synth_preset="tiny")
dm.prepare_data()
stats = dataset_stats(dm.data_root, max_maps=50)
display(Markdown(to_markdown(stats)))""",
        ),
        ("code", "plot_dataset_statistics(stats);"),
        ("md", "## One scan graph of the dataset (kNN edges, k = 4, 3 m)"),
        (
            "code",
            """\
scan = read_topology_map(sorted(dm.data_root.glob("*/scans/*/topology_map.json"))[0])
scan.knn_edges(k=4, max_dist=3.0)
plot_scene_graph(scan, labels=True).set_title(f"{scan.num_nodes} nodes");""",
        ),
        (
            "md",
            "## The real ScanNet-SG graph (`../shared/data`, when present)\n\n"
            "Drawn with the edges stored in the file.",
        ),
        (
            "code",
            """\
if REAL_GRAPH.exists():
    real = read_topology_map(REAL_GRAPH)
    plot_scene_graph(real, labels=True).set_title(str(REAL_GRAPH.parent.name))""",
        ),
    ],
    "02_matching_visualisation.ipynb": [
        (
            "md",
            "# Matching visualisation\n\nZero-shot matching of test pairs, drawn as "
            "in the paper's figures: correct matches green, incorrect red, missed "
            "ground-truth pairs grey dashed. Graph A (the query) is lifted above "
            "graph B.",
        ),
        ("code", SETUP),
        (
            "code",
            """\
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.pair import graphs_from_pair
from sga.data.pair import collate, dense_batch
from sga.models.baselines import run_baseline
from sga.pipelines.align_graphs import align
from sga.report.viz import plot_matches

dm = ScanNetSGDataModule(synth_preset="tiny", task="all")
dm.prepare_data()
dm.setup("test")
tests = dict(zip(dm.group_names("test"), dm.test_dataloader()))
list(tests)""",
        ),
        (
            "md",
            "## Frame-to-scan (F2S, cross-scan group): VLM+Bert cosine\n\nEach frame "
            "node takes its most similar scan node above the threshold "
            "(many-to-one allowed).",
        ),
        (
            "code",
            """\
pair = tests["cross"].dataset[0]
frame, scan, gt = graphs_from_pair(pair)
pred = run_baseline("vlm_bert", dense_batch(collate([pair])))[0]
plot_matches(frame, scan, pred, gt, title="F2S, VLM+Bert CosSim");""",
        ),
        (
            "md",
            "## Subscan-to-subscan (S2S): cosine + geometric verification\n\n"
            "`sga.align.align` fits the rigid transform B<-A with RANSAC + Kabsch "
            "on the cosine candidates and re-associates the nodes with it; graph A "
            "is drawn moved by the estimate.",
        ),
        (
            "code",
            """\
pair = tests["subscan"].dataset[2]  # 18 and 10 nodes, 10 ground-truth pairs
sub0, sub1, gt = graphs_from_pair(pair)
pred = run_baseline("vlm_bert", dense_batch(collate([pair])))[0]
plot_matches(sub0, sub1, pred, gt, title="S2S, VLM+Bert CosSim")
result = align(sub0, sub1)
plot_matches(
    sub0,
    sub1,
    result.matches0,
    gt,
    transform0=result.transformation,
    title=f"S2S, + RANSAC ({result.num_inliers} inliers)",
);""",
        ),
    ],
    "03_results.ipynb": [
        (
            "md",
            "# Results\n\nThe evaluation tables of `python -m sga.evaluate` "
            "(`runs/demo/results.json` after `make demo`); without one, a quick "
            "evaluation of two zero-shot baselines on 50 pairs per group of the tiny "
            "synthetic set is run here.",
        ),
        ("code", SETUP),
        (
            "code",
            """\
from pathlib import Path

from sga.report.viz import load_results, plot_results, results_markdown

found = [p for p in ("runs/demo/results.json", "../runs/demo/results.json")
         if Path(p).exists()]
found""",
        ),
        (
            "code",
            """\
if not found:
    from sga.data.datamodule import ScanNetSGDataModule
    from sga.evaluate import main as evaluate

    dm = ScanNetSGDataModule(synth_preset="tiny")
    dm.prepare_data()
    evaluate(
        ["--data-root", str(dm.data_root), "--max-pairs", "50", "--tune-trials", "0"]
        + ["--baselines", "vlm", "vlm_bert", "--out", "runs/notebook_eval"]
    )
    found = ["runs/notebook_eval/results.json"]
results = load_results(found[0])
display(Markdown(results_markdown(results)))""",
        ),
        ("code", "plot_results(results);"),
    ],
}


def build(name: str) -> nbformat.NotebookNode:
    """One notebook, without outputs, with the python3 kernel."""
    cells = [
        new_markdown_cell(src) if kind == "md" else new_code_cell(src)
        for kind, src in NOTEBOOKS[name]
    ]
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def main(out: Path = OUT) -> list[Path]:
    """Write every notebook into `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in NOTEBOOKS:
        nb = build(name)
        for i, cell in enumerate(nb.cells):  # stable ids: reproducible files
            cell["id"] = f"{Path(name).stem[:2]}-{i:02d}"
        nbformat.validate(nb)
        path = out / name
        path.write_text(nbformat.writes(nb) + "\n")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT):
        print(p)
