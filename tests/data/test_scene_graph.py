"""SceneGraph: kNN edges, rigid transforms, subgraphs, validation."""

from __future__ import annotations

import math

import pytest
import torch

from sga.data import DataError, SceneGraph, knn_edges
from sga.data.scene_graph import matrix_to_quat, quat_multiply, quat_to_matrix


def random_rotation(gen: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def make_graph(n: int = 6, seed: int = 0) -> SceneGraph:
    g = torch.Generator().manual_seed(seed)
    return SceneGraph(
        ids=[str(i) for i in range(n)],
        names=["chair"] * n,
        pos=torch.rand(n, 3, generator=g, dtype=torch.float64) * 4,
        vl=torch.randn(n, 8, generator=g),
        text=torch.randn(n, 5, generator=g),
        size=torch.rand(n, 3, generator=g),
    )


def test_knn_edges_match_brute_force():
    pos = torch.tensor([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [10, 0, 0]])
    ei = knn_edges(pos, k=2, max_dist=3.0)
    got = sorted(map(tuple, ei.t().tolist()))
    # centre 0 <- 1, 2; centre 1 <- 0, 2; centre 2 <- 1, 0; node 3 is too far
    assert got == sorted([(1, 0), (2, 0), (0, 1), (2, 1), (1, 2), (0, 2)])
    assert knn_edges(pos[:1], k=4).shape == (2, 0)
    assert knn_edges(pos, k=4, max_dist=None).shape == (2, 12)


def test_knn_edges_invariant_under_rigid_motion():
    gen = torch.Generator().manual_seed(1)
    g = make_graph(12)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = random_rotation(gen)
    T[:3, 3] = torch.tensor([3.0, -2.0, 5.0])
    moved = g.transform(T)
    assert torch.equal(g.knn_edges(k=4), moved.knn_edges(k=4))


def test_transform_moves_positions_and_boxes():
    gen = torch.Generator().manual_seed(2)
    g = make_graph()
    R = random_rotation(gen)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R, torch.tensor([1.0, 2.0, 3.0])
    m = g.transform(T)
    assert torch.allclose(m.pos, g.pos @ R.T + T[:3, 3], atol=1e-12)
    assert torch.allclose(
        quat_to_matrix(m.rot.double()), R @ quat_to_matrix(g.rot.double()), atol=1e-9
    )
    back = torch.linalg.inv(T)
    assert torch.allclose(m.transform(back).pos, g.pos, atol=1e-9)
    with pytest.raises(DataError, match="orthonormal"):
        g.transform(torch.diag(torch.tensor([2.0, 1, 1, 1])))


def test_quaternion_helpers_round_trip():
    gen = torch.Generator().manual_seed(3)
    for _ in range(20):
        R = random_rotation(gen)
        assert torch.allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-9)
    q = matrix_to_quat(random_rotation(gen))
    ident = torch.tensor([0.0, 0, 0, 1], dtype=torch.float64)
    assert torch.allclose(quat_multiply(ident, q), q)
    half = torch.tensor([0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    assert torch.allclose(
        quat_to_matrix(quat_multiply(half, half)),
        torch.diag(torch.tensor([-1.0, -1, 1])),
        atol=1e-6,
    )


def test_subgraph_keeps_induced_edges():
    g = make_graph(6)
    g.knn_edges(k=3, max_dist=None)
    sub = g.subgraph([4, 1, 2])
    assert sub.ids == ["4", "1", "2"]
    assert torch.equal(sub.pos, g.pos[[4, 1, 2]])
    old = {(g.ids[s], g.ids[t]) for s, t in g.edge_index.t().tolist()}
    new = {(sub.ids[s], sub.ids[t]) for s, t in sub.edge_index.t().tolist()}
    assert new == {e for e in old if set(e) <= {"4", "1", "2"}}


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pos": torch.zeros(3, 2)}, "pos"),
        ({"pos": torch.tensor([[0.0, 0, float("nan")]] * 3)}, "pos"),
        ({"vl": torch.full((3, 4), float("inf"))}, "vl"),
        ({"names": ["a"]}, "names"),
        ({"ids": ["a", "a", "b"]}, "ids"),
        ({"edge_index": torch.tensor([[0], [5]])}, "edge_index"),
    ],
)
def test_bad_graphs_raise_data_error(kwargs, field):
    base = {"ids": ["a", "b", "c"], "names": ["x"] * 3, "pos": torch.zeros(3, 3)}
    base.update(kwargs)
    with pytest.raises(DataError, match=field):
        SceneGraph(**base)
