"""Tiny released-layout pair dicts and scene graphs for tests of writers and
readers (importable from every test: tests/ is on sys.path through its conftest)."""

from __future__ import annotations

import numpy as np


def tiny_samples(n: int, seed: int = 0) -> list[dict]:
    """`n` pairs of a 3-node and a 5-node graph (4-d VL, 6-d text features)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        s = {}
        for side, m in (("0", 3), ("1", 5)):
            s[f"keypoints{side}"] = rng.uniform(0, 1, (m, 3))
            s[f"descriptors{side}"] = rng.standard_normal((m, 4))
            s[f"text_embedding{side}"] = rng.standard_normal((m, 6)).astype(np.float32)
            s[f"bbox{side}"] = rng.uniform(0, 0.2, (m, 3))
        s["matches0"] = np.array([0, -1, 2])
        out.append(s)
    return out


def tiny_graph(  # noqa: ANN201 (sga imported lazily)
    n: int, seed: int = 0, vl: bool = True, vl_dim: int = 8, text_dim: int = 5
):
    """A SceneGraph of `n` chairs (positions in a 4 m cube, `vl_dim`-d VL or
    none, `text_dim`-d text)."""
    from sga.data import SceneGraph

    rng = np.random.default_rng(seed)
    feats = rng.standard_normal((n, vl_dim)).astype(np.float32)
    return SceneGraph(
        ids=[str(i) for i in range(n)],
        names=["chair"] * n,
        pos=rng.uniform(0, 4, (n, 3)),
        vl=feats if vl else None,
        text=rng.standard_normal((n, text_dim)).astype(np.float32),
        size=rng.uniform(0.1, 1, (n, 3)),
    )
