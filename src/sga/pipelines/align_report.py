"""A user's ground truth for :func:`sga.pipelines.align_graphs.align` (an
``{id_a: id_b}`` file or equal node ids), its per-pair metrics, and an alignment
as JSON. M: nodes of graph A.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.io import LabelSpace, read_json, write_scene_graph
from sga.data.scene_graph import SceneGraph
from sga.metrics.matching import matching_metrics_per_sample
from sga.pipelines.align_candidates import _source
from sga.pipelines.align_graphs import Alignment


def place_word(same_place: bool | None) -> str:
    """``same`` / ``unsure`` / ``different`` of an alignment's same_place."""
    return "unsure" if same_place is None else ("same" if same_place else "different")


def read_pairs(path: str | Path) -> dict[str, str]:
    """A ground-truth file: a JSON object {id_a: id_b} (strict JSON).

    Raises:
        DataError: unreadable, not JSON, or not an object of strings/numbers.
    """
    doc = read_json(path)
    if not isinstance(doc, dict) or not all(
        isinstance(v, str | int) and not isinstance(v, bool) for v in doc.values()
    ):
        raise DataError("must be a JSON object {id_a: id_b}", path=path)
    return {str(k): str(v) for k, v in doc.items()}


def ground_truth(
    graph0: SceneGraph,
    graph1: SceneGraph,
    pairs: dict[str, str] | None = None,
    by_id: bool = False,
    source: str | None = None,
) -> np.ndarray:
    """Ground-truth matches0 `[M]` from an {id_a: id_b} dict or from equal node ids.

    Raises:
        DataError: an id of `pairs` that is not in its graph (naming `source`).
    """
    gt = np.full(graph0.num_nodes, -1, dtype=np.int64)
    i0 = {n: i for i, n in enumerate(graph0.ids)}
    i1 = {n: i for i, n in enumerate(graph1.ids)}
    if pairs is not None:
        for a, b in pairs.items():
            if str(a) not in i0 or str(b) not in i1:
                missing = str(a) if str(a) not in i0 else str(b)
                side = "A" if str(a) not in i0 else "B"
                raise DataError(
                    f"node id '{missing}' is not in graph {side}", path=source
                )
            gt[i0[str(a)]] = i1[str(b)]
    elif by_id:
        for n, i in i0.items():
            gt[i] = i1.get(n, -1)
    return gt


def label_ground_truth(
    graph0: SceneGraph,
    graph1: SceneGraph,
    transform: np.ndarray,
    max_dist: float = 1.0,
) -> np.ndarray:
    """Ground-truth matches0 `[M]` of two graphs of one place in a known relation:
    each node of A is matched to the nearest node of B of the same semantic label
    (``meta["semantic_labels"]`` when both graphs carry them, else the names)
    whose centre is at most `max_dist` away once A is moved by `transform`
    (B<-A); none within it: no partner. Many-to-one is allowed, as in ScanNet-SG
    (a mapper that splits one object in two has two correct matches).
    """

    def labels(g: SceneGraph) -> list:
        got = g.meta.get("semantic_labels")
        return list(got) if got is not None and None not in got else list(g.names)

    l0, l1 = labels(graph0), labels(graph1)
    if (graph0.meta.get("semantic_labels") is None) != (
        graph1.meta.get("semantic_labels") is None
    ):
        l0, l1 = list(graph0.names), list(graph1.names)
    T = np.asarray(transform, np.float64)
    p0 = graph0.pos.double().numpy() @ T[:3, :3].T + T[:3, 3]
    p1 = graph1.pos.double().numpy()
    d = np.linalg.norm(p0[:, None] - p1[None], axis=-1)  # [M, N]
    same = np.array([[a == b for b in l1] for a in l0], bool).reshape(d.shape)
    d = np.where(same & (d <= max_dist), d, np.inf)
    gt = np.full(graph0.num_nodes, -1, dtype=np.int64)
    if d.size:
        best = d.argmin(axis=1)
        ok = np.isfinite(d[np.arange(len(d)), best])
        gt[ok] = best[ok]
    return gt


def metrics(pred0: np.ndarray, gt0: np.ndarray) -> dict[str, float]:
    """Accuracy, precision, recall, F1 of one pair (:mod:`sga.metrics` definitions)."""
    m = matching_metrics_per_sample(
        torch.as_tensor(pred0)[None], torch.as_tensor(gt0)[None]
    )
    return {k: float(m[k][0]) for k in ("accuracy", "precision", "recall", "f1")}


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def to_json(
    result: Alignment,
    graph0: SceneGraph,
    graph1: SceneGraph,
    gt0: np.ndarray | None = None,
) -> dict[str, Any]:
    """The result as plain JSON-able data (see the module docstring)."""
    matches = []
    for i in np.flatnonzero(result.matches0 >= 0):
        j = int(result.matches0[i])
        matches.append(
            {
                "id_a": graph0.ids[i],
                "id_b": graph1.ids[j],
                "index_a": int(i),
                "index_b": j,
                "name_a": graph0.names[i],
                "name_b": graph1.names[j],
                "score": _num(result.scores[i]),
                "similarity": _num(result.similarity[i]),
                "distance": _num(result.distance[i]),
                "tolerance": _num(result.tolerance[i]),
                "verification": str(result.status[i]),
            }
        )
    model_matches = [
        {
            "id_a": graph0.ids[i],
            "id_b": graph1.ids[int(result.model_matches0[i])],
            "index_a": int(i),
            "index_b": int(result.model_matches0[i]),
            "score": _num(result.model_scores[i]),
            "kept": bool(result.matches0[i] == result.model_matches0[i]),
        }
        for i in np.flatnonzero(result.model_matches0 >= 0)
    ]
    doc: dict[str, Any] = {
        "graph_a": _source(graph0, "graph A"),
        "graph_b": _source(graph1, "graph B"),
        "num_nodes_a": graph0.num_nodes,
        "num_nodes_b": graph1.num_nodes,
        "matches": matches,
        "num_matches": len(matches),
        "model_matches": model_matches,
        "num_model_matches": len(model_matches),
        "transform_b_from_a": None
        if result.transformation is None
        else result.transformation.tolist(),
        "num_inliers": result.num_inliers,
        "num_candidates": result.num_candidates,
        "verified": result.verified,
        "confidence": result.confidence,
        "num_consistent_by_chance": result.chance,
        "same_place": result.same_place,
        "place": place_word(result.same_place),
        **result.info,
    }
    if gt0 is not None:
        doc["metrics"] = metrics(result.matches0, gt0)
        doc["model_metrics"] = metrics(result.model_matches0, gt0)
    return doc


def summary_line(doc: dict[str, Any]) -> str:
    """One line of an alignment's JSON (:func:`to_json`) for a person."""
    line = (
        f"{doc['num_matches']} matches of {doc['num_nodes_a']} nodes, "
        f"{doc['num_inliers']}/{doc['num_candidates']} candidates consistent, "
        f"same place: {doc['place']}"
    )
    if "cloud_registration" in doc:
        cr = doc["cloud_registration"]
        line += f", clouds: {cr['method']} fitness {cr['fitness']:.3f}"
        if cr.get("overrules_matches"):
            line += " (another pose than the verified matches')"
    if "metrics" in doc:
        line += ", " + ", ".join(f"{k} {v:.3f}" for k, v in doc["metrics"].items())
    return line


def write_alignment_dsg(
    path: str | Path,
    graph0: SceneGraph,
    graph1: SceneGraph,
    result: Alignment,
    labelspace: LabelSpace | None = None,
) -> None:
    """Graph A as a Spark-DSG file (its objects layer, labels and label space)
    with the alignment: each matched node's metadata holds ``sga_match`` (B's
    node id, score, verification status); the graph's metadata holds
    ``sga_alignment`` (graph B's file, the transform B<-A, same_place,
    confidence). Written crash-safely; spark-dsg reads it back.
    """
    per_node = []
    for i in range(graph0.num_nodes):
        j = int(result.matches0[i])
        per_node.append(
            {}
            if j < 0
            else {
                "sga_match": {
                    "id_b": graph1.ids[j],
                    "score": _num(result.scores[i]),
                    "verification": str(result.status[i]),
                }
            }
        )
    T = result.transformation
    meta = {
        "sga_alignment": {
            "graph_b": _source(graph1, "graph B"),
            "transform_b_from_a": None if T is None else T.tolist(),
            "same_place": place_word(result.same_place),
            "confidence": result.confidence,
        }
    }
    write_scene_graph(
        graph0,
        path,
        "spark_dsg",
        labelspace=labelspace,
        node_metadata=per_node,
        metadata=meta,
    )
