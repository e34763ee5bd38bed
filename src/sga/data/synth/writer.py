"""Writing one synthetic scene's files: pair pickles and topology maps (the
released layout) or the native shards (the compact layout).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from sga.data.cache import write_shard
from sga.data.durable import (
    atomic_write,
)
from sga.data.io import (
    pickle_name,
    released_side,
    write_topology_map,
)
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.data.synth.presets import (
    SynthConfig,
)
from sga.data.synth.render import VL_DIM, Features, Node, box_quat

OPEN_VOCAB_SCANS = "test_open_vocab"


def scan_id(index: int, scan: int) -> str:
    """ScanNet-style scan name, e.g. `scene0012_01`."""
    return f"scene{index:04d}_{scan:02d}"


def _frame_range(cfg: SynthConfig) -> tuple[float, float]:
    """Lower bound and span (m) of the released normalised positions."""
    b = cfg.bound * 1.1
    return -b, 2 * b


class _Writer:
    """Turns nodes into released-layout arrays and writes one scene's files."""

    def __init__(
        self,
        root: Path,
        cfg: SynthConfig,
        feats: Features,
        rng: np.random.Generator,
        layout: str = "released",
    ) -> None:
        self.root, self.cfg, self.feats, self.rng = root, cfg, feats, rng
        self.layout = layout
        self.lo, self.scale = _frame_range(cfg)
        self.written: list[tuple[str, str, str, str]] = []  # compact: the shards

    def arrays(self, nodes: list[Node], T: np.ndarray) -> dict[str, np.ndarray]:
        """Positions/boxes moved by the rigid `T` (room -> output frame)."""
        n = len(nodes)
        R, t = T[:3, :3], T[:3, 3]
        pos = np.array([R @ nd.center + t for nd in nodes]).reshape(n, 3)
        sizes, quats = [], []
        for nd in nodes:
            sz, q = box_quat(nd.size, R @ nd.rot)
            sizes.append(sz)
            quats.append(q)
        vl = np.array([nd.vl for nd in nodes]).reshape(n, VL_DIM)
        vl /= np.linalg.norm(vl, axis=1, keepdims=True)
        vl *= self.cfg.vl_norm * np.exp(0.01 * self.rng.standard_normal((n, 1)))
        text = self.feats.text[[self.feats.index[nd.label] for nd in nodes]]
        text = text.reshape(n, self.feats.text.shape[1])
        return {
            "pos": pos,
            "size": np.array(sizes).reshape(n, 3),
            "rot": np.array(quats).reshape(n, 4),
            "vl": vl,
            "text": text.astype(np.float32),
            "names": [nd.label for nd in nodes],
        }

    def side(self, a: dict[str, np.ndarray], k: str) -> dict[str, np.ndarray]:
        """The four per-graph arrays of a pair sample, suffix k."""
        out = released_side(
            a["pos"], a["vl"], a["text"], a["size"], self.lo, self.scale, k
        )
        kp = out[f"keypoints{k}"]
        if kp.size and (kp.min() < 0 or kp.max() > 1):
            raise RuntimeError("synthetic position outside the declared range")
        return out

    @staticmethod
    def scene_graph(a: dict[str, np.ndarray], ids: list[str]) -> SceneGraph:
        """The SceneGraph of :meth:`arrays`' output (no edges)."""
        return SceneGraph(
            ids=ids,
            names=a["names"],
            pos=a["pos"],
            vl=a["vl"],
            text=a["text"].astype(np.float64),
            size=a["size"],
            rot=a["rot"],
        )

    def topology_map(
        self, a: dict[str, np.ndarray], ids: list[str], path: Path
    ) -> None:
        """Write a scan graph as `topology_map.json` (released layout only)."""
        if self.layout != "released":
            return
        g = self.scene_graph(a, ids)
        g.knn_edges()
        write_topology_map(g, path)

    def pairs(
        self, samples: list[dict], split: str, kind: str, index: int, ov: bool
    ) -> None:
        """Write one scene's pairs of one kind (self, cross, subscan) of a split:
        pickles in the released layout, a shard in the compact one."""
        if self.layout == "released":
            folder = "pkl_open_vocab/test" if ov else f"pkl/{split}"
            self.pickles(samples, folder, kind, index)
            return
        task = "s2s" if kind == "subscan" else "f2s"
        group = "open_vocab" if ov else kind
        name = pickle_name(f"open_vocab_{kind}" if ov else kind, index, 0)[:-4]
        write_shard(
            samples,
            self.root / "shards" / split / name,
            self.scale,
            KNN_K,
            KNN_MAX_DIST,
            task,
            group,
            f"synthetic scene {index} ({group})",
            private=True,  # in the dataset's temporary folder
        )
        self.written.append((split, name, task, group))

    def pickles(
        self, samples: list[dict], folder: str, kind: str, index: int
    ) -> list[str]:
        """Write samples in chunks `data_list_<kind>_matching_<index>_<c>.pkl`."""
        names = []
        for c in range(0, len(samples), self.cfg.chunk):
            name = f"{folder}/{pickle_name(kind, index, c // self.cfg.chunk)}"
            with atomic_write(self.root / name) as f:
                pickle.dump(samples[c : c + self.cfg.chunk], f, protocol=4)
            names.append(name)
        return names
