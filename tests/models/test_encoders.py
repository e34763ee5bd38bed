"""Encoders: rigid-motion invariance (DGSA), yaw-only invariance (T-GNN),
permutation equivariance, flat batches, feature switches, tiny graphs."""

from __future__ import annotations

import math

import pytest
import torch

from _paper import training
from sga.data import knn_edges
from sga.models import DGSAEncoder, FFNEncoder, NodeEncoder, TGNNEncoder

DV, DT = 12, 10


def make(cls: type[NodeEncoder], **kw) -> NodeEncoder:
    args = dict(vl_dim=DV, text_dim=DT, width=32, out_dim=24, size_hidden=8)
    if cls is not FFNEncoder:
        args.update(heads=4, layers=2, pe_dim=8)
    args.update(kw)
    torch.manual_seed(0)
    return cls(**args).double().eval()


def graph(n: int = 11, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    pos = torch.randn(n, 3, generator=gen, dtype=torch.float64) * 1.5
    feats = dict(
        vl=torch.randn(n, DV, generator=gen, dtype=torch.float64),
        text=torch.randn(n, DT, generator=gen, dtype=torch.float64),
        size=torch.rand(n, 3, generator=gen, dtype=torch.float64),
    )
    return pos, knn_edges(pos, k=4, max_dist=None), feats


def rot_z(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)


def rot_x(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)


def rot_y(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


ALL = [DGSAEncoder, TGNNEncoder, FFNEncoder]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dgsa_encoder_se3_invariant(seed):
    enc = make(DGSAEncoder)
    pos, ei, f = graph(seed=seed)
    gen = torch.Generator().manual_seed(seed + 10)
    a = torch.rand(3, generator=gen).tolist()
    rot = rot_z(6 * a[0]) @ rot_x(3 * a[1] - 1.5) @ rot_y(3 * a[2] - 1.5)
    t = torch.randn(3, generator=gen, dtype=torch.float64) * 10
    out = enc(pos, ei, **f)
    torch.testing.assert_close(enc(pos @ rot.T + t, ei, **f), out, atol=1e-6, rtol=0)


def test_tgnn_yaw_invariant_not_pitch_invariant():
    enc = make(TGNNEncoder)
    pos, ei, f = graph()
    out = enc(pos, ei, **f)
    t = torch.tensor([3.0, -2.0, 0.5], dtype=torch.float64)
    yawed = enc(pos @ rot_z(1.1).T + t, ei, **f)
    torch.testing.assert_close(yawed, out, atol=1e-6, rtol=0)
    pitched = enc(pos @ rot_x(0.6).T, ei, **f)
    assert (pitched - out).abs().max() > 1e-3


@pytest.mark.parametrize("cls", ALL)
def test_permutation_equivariant(cls):
    enc = make(cls)
    pos, ei, f = graph()
    n = pos.shape[0]
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(3))
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(n)
    out = enc(pos[perm], inv[ei], **{k: v[perm] for k, v in f.items()})
    torch.testing.assert_close(out, enc(pos, ei, **f)[perm], atol=1e-9, rtol=0)


@pytest.mark.parametrize("cls", ALL)
def test_flat_batch_equals_separate_graphs(cls):
    enc = make(cls)
    pos_a, ei_a, fa = graph(5, seed=4)
    pos_b, ei_b, fb = graph(8, seed=5)
    pos = torch.cat([pos_a, pos_b + 100.0])  # edges never cross graphs
    ei = torch.cat([ei_a, ei_b + 5], dim=1)
    f = {k: torch.cat([fa[k], fb[k]]) for k in fa}
    out = enc(pos, ei, **f)
    torch.testing.assert_close(out[:5], enc(pos_a, ei_a, **fa), atol=1e-9, rtol=0)
    torch.testing.assert_close(out[5:], enc(pos_b, ei_b, **fb), atol=1e-9, rtol=0)


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_tiny_graphs_finite_with_gradients(cls, n):
    enc = make(cls)
    enc.train()
    pos, ei, f = graph(n)
    f = {k: v.requires_grad_(True) for k, v in f.items()}
    out = enc(pos, ei, **f)
    assert out.shape == (n, 24)
    out.pow(2).sum().backward()
    assert torch.isfinite(out).all()
    for v in f.values():
        assert v.grad is not None and torch.isfinite(v.grad).all()


@pytest.mark.parametrize("cls", ALL)
def test_feature_switches(cls):
    pos, ei, f = graph()
    enc = make(cls, use_vl=True, use_text=False, use_size=False)
    out = enc(pos, ei, vl=f["vl"])  # text and size may be None when switched off
    assert out.shape == (pos.shape[0], 24)
    other = enc(pos, ei, vl=f["vl"], text=f["text"] * 7, size=f["size"] + 3)
    torch.testing.assert_close(out, other, atol=0, rtol=0)
    with pytest.raises(ValueError, match="uses vl"):
        enc(pos, ei, text=f["text"])
    with pytest.raises(ValueError, match="width"):
        make(cls)(pos, ei, vl=f["vl"][:, :5], text=f["text"], size=f["size"])
    with pytest.raises(ValueError):
        make(cls, use_vl=False, use_text=False, use_size=False)


@pytest.mark.parametrize("cls", ALL)
def test_absent_features_take_the_learned_missing_vector(cls):
    pos, ei, f = graph()
    enc = make(cls, learn_missing=True)
    absent = torch.zeros(pos.shape[0], dtype=torch.bool)
    absent[[0, 3, 4]] = True
    out = enc(pos, ei, **f, vl_mask=~absent)
    # what an absent node's row holds does not matter ...
    vl = f["vl"].clone()
    vl[absent] = 1e3
    other = enc(pos, ei, vl=vl, text=f["text"], size=f["size"], vl_mask=~absent)
    torch.testing.assert_close(out, other, atol=0, rtol=0)
    # ... it reads as the missing vector, which is not a zero feature
    vl[absent] = enc.missing_vl.detach()
    same = enc(pos, ei, vl=vl, text=f["text"], size=f["size"])
    torch.testing.assert_close(out, same, atol=1e-12, rtol=0)
    vl[absent] = 0.0
    zeros = enc(pos, ei, vl=vl, text=f["text"], size=f["size"])
    assert not torch.allclose(out, zeros)
    # an all-present mask is the same as no mask
    torch.testing.assert_close(
        enc(pos, ei, **f, vl_mask=~torch.zeros_like(absent)), enc(pos, ei, **f)
    )
    # text works the same way; gradients reach the missing vectors, and they
    # take part even where nothing is missing (DDP: every parameter used)
    enc.train()
    enc(pos, ei, **f).sum().backward()
    assert enc.missing_vl.grad is not None and not enc.missing_vl.grad.any()
    enc.zero_grad()
    enc.train()
    enc(pos, ei, **f, vl_mask=~absent, text_mask=~absent).sum().backward()
    for p in (enc.missing_vl, enc.missing_text):
        assert p.grad is not None and p.grad.abs().sum() > 0


@pytest.mark.parametrize("cls", ALL)
def test_absent_features_are_refused_without_learn_missing(cls):
    pos, ei, f = graph()
    enc = make(cls)
    assert enc.missing_vl is None and "missing_vl" not in enc.state_dict()
    mask = torch.ones(pos.shape[0], dtype=torch.bool)
    enc(pos, ei, **f, vl_mask=mask)  # all present: fine
    mask[2] = False
    with pytest.raises(ValueError, match="learn_missing"):
        enc(pos, ei, **f, vl_mask=mask)


def test_default_paper_config_shapes():
    """DGSAEncoder() is the paper's encoder: heads, layers, dropout and width as
    its appendix states them (read from the paper), on 256-d VL + 384-d SBERT."""
    paper = training()
    torch.manual_seed(0)
    enc = DGSAEncoder()
    assert len(enc.convs) == paper["layers"] and enc.convs[0].heads == paper["heads"]
    assert enc.convs[0].dropout == paper["dropout"] and enc.out_dim == paper["width"]
    pos = torch.randn(6, 3)
    out = enc(
        pos, knn_edges(pos), torch.randn(6, 256), torch.randn(6, 384), torch.rand(6, 3)
    )
    assert out.shape == (6, paper["width"])


def test_real_topology_map_rigid_invariance(real_topology_map):
    from sga.data.io import read_topology_map

    g = read_topology_map(real_topology_map)
    g.knn_edges(k=4, max_dist=3.0)
    pos = g.pos.double()
    vl, text = g.vl.double(), g.text.double()
    torch.manual_seed(0)
    enc = (
        DGSAEncoder(
            vl_dim=vl.shape[1],
            text_dim=text.shape[1],
            width=32,
            out_dim=16,
            heads=4,
            layers=2,
        )
        .double()
        .eval()
    )
    out = enc(pos, g.edge_index, vl, text, g.size.double())
    assert out.shape == (g.num_nodes, 16) and torch.isfinite(out).all()
    rot = rot_z(0.3) @ rot_x(0.9) @ rot_y(-0.5)
    moved = enc(pos @ rot.T + 7.0, g.edge_index, vl, text, g.size.double())
    torch.testing.assert_close(moved, out, atol=1e-6, rtol=0)
