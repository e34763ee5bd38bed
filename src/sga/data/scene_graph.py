"""The scene graph model. N: nodes, Dv: vision-language dim, Dt: text dim, E: edges."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from sga.data.errors import DataError

MODALITIES = ("vl", "text")  # node features a graph may lack (the box size it has)

# kNN edges of every graph sga builds (the paper's default graph construction)
KNN_K = 4  # neighbours per node
KNN_MAX_DIST = 3.0  # longest edge in metres
_KNN_BLOCK = 1 << 22  # distance entries per block of knn_edges
#: `meta` entries that hold one value per node (kept in step by `subgraph`)
NODE_META = ("semantic_labels", "node_layers", "object_rot")
#: `meta` flag: the graph's z axis is the gravity axis (a ground robot's map)
UPRIGHT = "upright"


def knn_edges(
    pos: torch.Tensor, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST
) -> torch.Tensor:
    """Directed kNN edges `[2, E]`: row 0 = neighbour j (source), row 1 = centre i.

    Each node i receives edges from its (at most) `k` nearest other nodes that are
    closer than `max_dist` (None = no limit). Built with `torch.cdist` + `topk`, so
    it needs no pyg-lib. Ties are broken by index (stable), so the result does not
    depend on anything but `pos`.
    """
    n = pos.shape[0]
    if n < 2 or k <= 0:
        return torch.empty(2, 0, dtype=torch.long, device=pos.device)
    p = pos.double()
    kk = min(k, n - 1)
    rows = max(1, _KNN_BLOCK // n)  # centres per block: memory O(rows * N)
    parts = []
    for a in range(0, n, rows):
        b = min(n, a + rows)
        dist = torch.cdist(p[a:b], p)  # [rows, N]
        r = torch.arange(b - a, device=pos.device)
        dist[r, r + a] = float("inf")  # no self edges
        # sort is stable, topk is not: stable order keeps ties deterministic
        d_sorted, idx = torch.sort(dist, dim=1, stable=True)
        d_sorted, idx = d_sorted[:, :kk], idx[:, :kk]  # [rows, kk]
        keep = torch.isfinite(d_sorted)
        if max_dist is not None:
            keep &= d_sorted <= max_dist
        centre = (r + a).unsqueeze(1).expand(b - a, kk)
        parts.append(torch.stack([idx[keep], centre[keep]], dim=0))
    return torch.cat(parts, dim=1)


@dataclass
class SceneGraph:
    """A 3D scene graph: object nodes with multimodal attributes and optional edges.

    Attributes:
        ids: node ids, one string per node.
        names: label text per node.
        pos: node positions `[N, 3]` (object box centres).
        vl: vision-language features `[N, Dv]` (e.g. GroundingDINO, 256-d) or None.
        text: text features `[N, Dt]` (SBERT, 384-d; 768-d in the JSON maps) or None.
        size: oriented box size `[N, 3]` (length, width, height).
        rot: box orientation as quaternions `[N, 4]` in (x, y, z, w) order.
        edge_index: `[2, E]` long, or None when the edges have not been built.
        edge_attrs: per-edge extra attributes kept for round trips (JSON maps).
        meta: free-form plain metadata (scene id, frame id, ...); the lists of
            :data:`NODE_META` hold one value per node; ``meta["upright"]``
            says that z is the gravity axis (:data:`UPRIGHT`).
    """

    ids: list[str]
    names: list[str]
    pos: torch.Tensor
    vl: torch.Tensor | None = None
    text: torch.Tensor | None = None
    size: torch.Tensor | None = None
    rot: torch.Tensor | None = None
    edge_index: torch.Tensor | None = None
    edge_attrs: list[dict] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ids = [str(i) for i in self.ids]
        self.names = [str(n) for n in self.names]
        n = len(self.ids)
        self.pos = _as_tensor(self.pos, "pos", (n, 3))
        if self.vl is not None:
            self.vl = _as_tensor(self.vl, "vl", (n, None))
        if self.text is not None:
            self.text = _as_tensor(self.text, "text", (n, None))
        if self.size is None:
            self.size = torch.zeros(n, 3, dtype=self.pos.dtype)
        self.size = _as_tensor(self.size, "size", (n, 3))
        if self.rot is None:
            self.rot = torch.zeros(n, 4, dtype=self.pos.dtype)
            self.rot[:, 3] = 1.0
        self.rot = _as_tensor(self.rot, "rot", (n, 4))
        if len(self.names) != n:
            raise DataError(f"{len(self.names)} names for {n} nodes", field="names")
        if len(set(self.ids)) != n:
            raise DataError("node ids are not unique", field="ids")
        if self.edge_index is not None:
            ei = torch.as_tensor(self.edge_index, dtype=torch.long)
            if ei.dim() != 2 or ei.shape[0] != 2:
                raise DataError(
                    f"shape {tuple(ei.shape)}, expected [2, E]", field="edge_index"
                )
            if ei.numel() and (ei.min() < 0 or ei.max() >= n):
                raise DataError(
                    "edge points at a node that does not exist", field="edge_index"
                )
            self.edge_index = ei

    @property
    def num_nodes(self) -> int:
        """Number of nodes N."""
        return len(self.ids)

    def __len__(self) -> int:
        return self.num_nodes

    def has(self, modality: str) -> bool:
        """Whether the graph carries features of `modality` (``"vl"``/``"text"``;
        None or 0 columns = absent)."""
        x = getattr(self, modality)
        return x is not None and x.shape[1] > 0

    def knn_edges(
        self, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST
    ) -> torch.Tensor:
        """Set and return kNN edges `[2, E]` (see :func:`knn_edges`)."""
        self.edge_index = knn_edges(self.pos, k=k, max_dist=max_dist)
        self.edge_attrs = None
        return self.edge_index

    def transform(self, T: torch.Tensor | np.ndarray) -> SceneGraph:
        """Return a copy moved by the rigid 4x4 transform `T` (positions and boxes)."""
        T = torch.as_tensor(T, dtype=torch.float64)
        if T.shape != (4, 4) or not torch.isfinite(T).all():
            raise DataError("transform must be a finite 4x4 matrix", field="T")
        R, t = T[:3, :3], T[:3, 3]
        if not torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-5):
            raise DataError("rotation part of T is not orthonormal", field="T")
        pos = (self.pos.double() @ R.T + t).to(self.pos.dtype)
        rot = quat_multiply(matrix_to_quat(R), self.rot.double()).to(self.rot.dtype)
        attrs = None
        if self.edge_attrs is not None:
            attrs = []
            for a in self.edge_attrs:
                a = dict(a)
                if "direction" in a:
                    d = torch.tensor(a["direction"], dtype=torch.float64) @ R.T
                    a["direction"] = d.tolist()
                attrs.append(a)
        meta = dict(self.meta)
        if meta.get(UPRIGHT) and abs(float(R[2, 2]) - 1.0) > 1e-6:
            del meta[UPRIGHT]  # tilted: z is no longer the gravity axis
        return replace(self, pos=pos, rot=rot, edge_attrs=attrs, meta=meta)

    def subgraph(self, index: Sequence[int] | torch.Tensor) -> SceneGraph:
        """Return the graph induced by the nodes `index` (in that order)."""
        idx = torch.as_tensor(index, dtype=torch.long).reshape(-1)
        n = self.num_nodes
        if idx.numel() and (idx.min() < 0 or idx.max() >= n):
            raise DataError("subgraph index out of range", field="index")
        ei, attrs = None, None
        if self.edge_index is not None:
            remap = torch.full((n,), -1, dtype=torch.long)
            remap[idx] = torch.arange(idx.numel())
            new = remap[self.edge_index]
            keep = (new >= 0).all(dim=0)
            ei = new[:, keep]
            if self.edge_attrs is not None:
                attrs = [a for a, k in zip(self.edge_attrs, keep.tolist()) if k]
        il = idx.tolist()
        return SceneGraph(
            ids=[self.ids[i] for i in il],
            names=[self.names[i] for i in il],
            pos=self.pos[idx],
            vl=None if self.vl is None else self.vl[idx],
            text=None if self.text is None else self.text[idx],
            size=self.size[idx],
            rot=self.rot[idx],
            edge_index=ei,
            edge_attrs=attrs,
            meta={
                k: [v[i] for i in il] if k in NODE_META and v is not None else v
                for k, v in self.meta.items()
            },
        )


def _as_tensor(x, name: str, shape: tuple[int | None, ...]) -> torch.Tensor:
    """Check shape and finiteness of a float array, return a float tensor."""
    t = torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x)
    if not t.is_floating_point():
        t = t.double()
    if t.dim() != len(shape) or any(
        s is not None and t.shape[i] != s for i, s in enumerate(shape)
    ):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise DataError(f"shape {list(t.shape)}, expected {want}", field=name)
    if not torch.isfinite(t).all():
        raise DataError("contains NaN or Inf", field=name)
    return t


def matrix_to_quat(R: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
    """Rotation matrix `[3, 3]` -> unit quaternion `[4]` (x, y, z, w), float64; a
    tensor in gives a tensor out (computed in numpy: the one implementation)."""
    if isinstance(R, torch.Tensor):
        return torch.from_numpy(matrix_to_quat(R.detach().double().cpu().numpy()))
    m = np.asarray(R, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
            0.25 * s,
        ]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [
            0.25 * s,
            (m[0, 1] + m[1, 0]) / s,
            (m[0, 2] + m[2, 0]) / s,
            (m[2, 1] - m[1, 2]) / s,
        ]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [
            (m[0, 1] + m[1, 0]) / s,
            0.25 * s,
            (m[1, 2] + m[2, 1]) / s,
            (m[0, 2] - m[2, 0]) / s,
        ]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [
            (m[0, 2] + m[2, 0]) / s,
            (m[1, 2] + m[2, 1]) / s,
            0.25 * s,
            (m[1, 0] - m[0, 1]) / s,
        ]
    q = np.array(q)
    return q / np.linalg.norm(q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternions `[..., 4]` (x, y, z, w) -> rotation matrices `[..., 3, 3]`."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product `a * b` of quaternions `[..., 4]` (x, y, z, w)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def shared_modalities(
    graph0: SceneGraph, graph1: SceneGraph, among: Sequence[str] = MODALITIES
) -> list[str]:
    """The feature modalities of `among` both graphs carry (:meth:`SceneGraph.has`)."""
    return [m for m in among if graph0.has(m) and graph1.has(m)]
