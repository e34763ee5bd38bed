"""DGSAConv: dense reference, invariances, edge cases; neighbour-pair index."""

from __future__ import annotations

import math

import pytest
import torch

from sga.nn import DGSAConv, neighbour_pairs
from sga.nn.triplet_conv import TripletConv, anticlockwise_triplets


def random_rotation(gen: torch.Generator) -> torch.Tensor:
    """A random rotation (QR of a Gaussian matrix) times a fixed pitch and roll."""
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    a, b = 0.7, -0.4  # pitch about x, roll about y
    rx = torch.tensor(
        [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]],
        dtype=torch.float64,
    )
    ry = torch.tensor(
        [[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]],
        dtype=torch.float64,
    )
    return q @ rx @ ry


def random_graph(gen: torch.Generator, n: int = 9) -> torch.Tensor:
    """Edges with 0..4 random distinct neighbours per node (node 0: none, 1: one)."""
    src, dst = [], []
    for i in range(n):
        k = {0: 0, 1: 1, 2: 2}.get(i, int(torch.randint(0, 5, (1,), generator=gen)))
        others = [j for j in torch.randperm(n, generator=gen).tolist() if j != i][:k]
        src += others
        dst += [i] * len(others)
    return torch.tensor([src, dst], dtype=torch.long)


def pe_reference(d: torch.Tensor, dim: int, scale: float, max_period: float):
    half = dim // 2
    freqs = torch.tensor(
        [max_period ** (-k / half) for k in range(half)], dtype=torch.float64
    )
    arg = d.reshape(-1, 1) * scale * freqs
    return torch.cat([arg.sin(), arg.cos()], -1)


def dense_reference(conv: DGSAConv, x, pos, edge_index) -> torch.Tensor:
    """The paper's equations, node by node, with the layer's weights."""
    h, dh = conv.heads, conv.head_dim
    outs = []
    for i in range(x.shape[0]):
        nbrs = [int(j) for j, c in edge_index.T.tolist() if c == i]

        def hvec(j: int, i: int = i) -> torch.Tensor:
            d = (pos[i] - pos[j]).norm()
            pe = pe_reference(d, conv.pe_dim, conv.pe_scale, conv.pe_max_period)[0]
            return torch.cat([pe, x[j]])

        o_cn = torch.zeros(h, dh, dtype=x.dtype)
        o_nn = torch.zeros(h, dh, dtype=x.dtype)
        if nbrs:
            hs = torch.stack([hvec(j) for j in nbrs])
            q = conv.lin_query(x[i]).view(h, dh)
            k = conv.lin_key(hs).view(-1, h, dh)
            v = conv.lin_value(hs).view(-1, h, dh)
            g = conv.gate(torch.stack([(pos[i] - pos[j]).norm() for j in nbrs]))
            a = torch.softmax((q * k).sum(-1) / math.sqrt(dh) * g[:, None], dim=0)
            o_cn = (a[..., None] * v).sum(0)
        for j in nbrs:
            others = [k for k in nbrs if k != j]
            if not others:
                continue
            qj = conv.lin_query_nn(hvec(j)).view(h, dh)
            hk = torch.stack([hvec(k) for k in others])
            kk = conv.lin_key_nn(hk).view(-1, h, dh)
            vk = conv.lin_value_nn(hk).view(-1, h, dh)
            g = conv.gate(torch.stack([(pos[j] - pos[k]).norm() for k in others]))
            b = torch.softmax((qj * kk).sum(-1) / math.sqrt(dh) * g[:, None], dim=0)
            o_nn = o_nn + (b[..., None] * vk).sum(0)
        o_nn = o_nn / max(len(nbrs), 1)
        outs.append(conv.norm(x[i] + conv.lin_out((o_cn + o_nn).reshape(-1))))
    return torch.stack(outs)


@pytest.fixture
def setup():
    gen = torch.Generator().manual_seed(0)
    n = 9
    conv = DGSAConv(16, heads=4, dropout=0.1, pe_dim=8).double().eval()
    x = torch.randn(n, 16, generator=gen, dtype=torch.float64)
    pos = torch.randn(n, 3, generator=gen, dtype=torch.float64) * 2
    return gen, conv, x, pos, random_graph(gen, n)


def test_neighbour_pairs_match_brute_force():
    gen = torch.Generator().manual_seed(1)
    ei = random_graph(gen, 12)
    a, b = neighbour_pairs(ei, 12)
    got = sorted(zip(a.tolist(), b.tolist(), strict=True))
    want = sorted(
        (e1, e2)
        for e1 in range(ei.shape[1])
        for e2 in range(ei.shape[1])
        if ei[1, e1] == ei[1, e2] and ei[0, e1] != ei[0, e2]
    )
    assert got == want
    deg = torch.bincount(ei[1], minlength=12)
    assert len(got) == int((deg * (deg - 1)).sum())
    e, _ = neighbour_pairs(torch.empty(2, 0, dtype=torch.long), 3)
    assert e.numel() == 0


def test_equals_dense_reference(setup):
    _, conv, x, pos, ei = setup
    got = conv(x, pos, ei)
    assert got.shape == x.shape
    torch.testing.assert_close(
        got, dense_reference(conv, x, pos, ei), atol=1e-6, rtol=0
    )


def test_edge_order_independent(setup):
    gen, conv, x, pos, ei = setup
    perm = torch.randperm(ei.shape[1], generator=gen)
    torch.testing.assert_close(
        conv(x, pos, ei[:, perm]), conv(x, pos, ei), atol=1e-9, rtol=0
    )


def test_rigid_motion_invariant(setup):
    gen, conv, x, pos, ei = setup
    rot = random_rotation(gen)
    t = torch.randn(3, generator=gen, dtype=torch.float64) * 5
    torch.testing.assert_close(
        conv(x, pos @ rot.T + t, ei), conv(x, pos, ei), atol=1e-6, rtol=0
    )


def test_permutation_equivariant(setup):
    gen, conv, x, pos, ei = setup
    n = x.shape[0]
    perm = torch.randperm(n, generator=gen)
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(n)
    out = conv(x[perm], pos[perm], inv[ei])
    torch.testing.assert_close(out, conv(x, pos, ei)[perm], atol=1e-9, rtol=0)


def test_isolated_and_single_nodes_finite_with_gradients(setup):
    _, conv, x, pos, ei = setup
    conv.train()
    x = x.clone().requires_grad_(True)
    out = conv(x, pos, ei)
    out.sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(x.grad).all()
    # node 0 has no neighbour: output = LayerNorm(x + W_o 0) = LN(x + b_o)
    conv.eval()
    want = conv.norm(x[0] + conv.lin_out.bias)
    torch.testing.assert_close(conv(x, pos, ei)[0], want, atol=1e-9, rtol=0)
    one = conv(x[:1], pos[:1], torch.empty(2, 0, dtype=torch.long))
    assert one.shape == (1, 16) and torch.isfinite(one).all()
    empty = conv(x[:0], pos[:0], torch.empty(2, 0, dtype=torch.long))
    assert empty.shape == (0, 16)


def test_repr_and_validation():
    assert repr(DGSAConv(32, heads=8)) == "DGSAConv(32, heads=8, pe_dim=32)"
    with pytest.raises(ValueError):
        DGSAConv(30, heads=8)


def test_anticlockwise_triplets_order():
    # centre 0 at origin, neighbours at azimuth 90, 0, 180 degrees
    pos = torch.tensor([[0.0, 0, 0], [0, 1, 0], [1, 0, 0], [-1, 0, 0]])
    ei = torch.tensor([[1, 2, 3], [0, 0, 0]])
    a, b, ang = anticlockwise_triplets(pos, ei, 4)
    pairs = sorted(zip(ei[0, a].tolist(), ei[0, b].tolist(), strict=True))
    assert pairs == [(1, 3), (2, 1), (3, 2)]  # 0 -> 90 -> 180 -> (wrap) 0 degrees
    torch.testing.assert_close(ang.sum(), torch.tensor(2 * math.pi))
    conv = TripletConv(8, heads=2, pe_dim=4).eval()
    out = conv(torch.randn(4, 8), pos, ei)
    assert out.shape == (4, 8) and torch.isfinite(out).all()


def test_dense_reference_on_full_knn_graph_and_duplicate_edges(setup):
    from sga.data import knn_edges

    _, conv, x, pos, _ = setup
    ei = knn_edges(pos, k=4, max_dist=None)  # every centre has 4 neighbours
    assert torch.bincount(ei[1]).min() == 4
    torch.testing.assert_close(
        conv(x, pos, ei), dense_reference(conv, x, pos, ei), atol=1e-6, rtol=0
    )
    dup = torch.cat([ei, ei[:, :1]], dim=1)  # one edge twice
    torch.testing.assert_close(
        conv(x, pos, dup), dense_reference(conv, x, pos, dup), atol=1e-6, rtol=0
    )


@pytest.mark.parametrize("k", [3, 5, 8])
def test_both_neighbour_pair_paths_equal_the_dense_reference(setup, monkeypatch, k):
    """Shifts (K <= ROLL_MAX_K) and the batched product (above) are the same
    attention: each equals the paper's equations on graphs below and above the
    switch, with padding (in-degree 0..K) and a duplicate edge."""
    from sga.data import knn_edges
    from sga.nn import dgsa

    gen, conv, _, _, _ = setup
    n = 12
    x = torch.randn(n, 16, generator=gen, dtype=torch.float64)
    pos = torch.randn(n, 3, generator=gen, dtype=torch.float64) * 2
    ei = knn_edges(pos, k=k, max_dist=None)
    ei = ei[:, torch.randperm(ei.shape[1], generator=gen)[: ei.shape[1] - 3]]
    ei = torch.cat([ei, ei[:, :1]], dim=1)  # padding and a duplicate source
    want = dense_reference(conv, x, pos, ei)
    for limit in (10**6, 0):  # shifts everywhere, then the product everywhere
        monkeypatch.setattr(dgsa, "ROLL_MAX_K", limit)
        torch.testing.assert_close(conv(x, pos, ei), want, atol=1e-6, rtol=0)


@pytest.mark.parametrize("grad", [True, False])
def test_fp32_on_onednn_equals_the_dense_reference(
    setup, monkeypatch, onednn_calls, grad
):
    """In fp32 the products run on oneDNN (sga.nn.linear.linear, where it
    runs): the dense reference's output (float64, the same weights), and with
    autograd the plain products' gradients, to fp32 rounding."""
    from sga.nn import linear as onednn

    _, conv, x, pos, ei = setup
    conv, x, pos = conv.float().train(grad), x.float(), pos.float()
    conv.dropout = 0.0

    def run():
        conv.zero_grad(set_to_none=True)
        with torch.set_grad_enabled(grad):
            y = conv(x, pos, ei)
            if grad:
                (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        return y.detach(), [p.grad for p in conv.parameters()]

    y, grads = run()
    assert bool(onednn_calls) == (grad and onednn._onednn_linear())
    ref64 = dense_reference(conv.double(), x.double(), pos.double(), ei).float()
    conv.float()
    torch.testing.assert_close(y, ref64.detach(), atol=1e-5, rtol=1e-5)
    monkeypatch.setattr(onednn, "_onednn_linear", lambda: False)
    ref, ref_grads = run()
    torch.testing.assert_close(y, ref, atol=1e-5, rtol=1e-5)
    for g, r in zip(grads, ref_grads, strict=True):
        assert (g is None) == (r is None)
        if g is not None:
            torch.testing.assert_close(g, r, atol=1e-4, rtol=1e-4)
