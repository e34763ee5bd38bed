"""SceneEmbedding: unit norm, padding independence, permutation invariance, empty."""

from __future__ import annotations

import torch

from sga.models import SceneEmbedding


def make() -> SceneEmbedding:
    torch.manual_seed(0)
    return SceneEmbedding(dim=16, heads=4, layers=2).double().eval()


def test_unit_norm_padding_and_permutation():
    model = make()
    gen = torch.Generator().manual_seed(1)
    desc = torch.randn(3, 6, 16, generator=gen, dtype=torch.float64)
    mask = torch.arange(6) < torch.tensor([[6], [3], [0]])
    out = model(desc, mask)
    assert out.shape == (3, 16)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(3, dtype=out.dtype))
    junk = torch.where(mask[..., None], desc, torch.randn_like(desc) * 1e3)
    torch.testing.assert_close(model(junk, mask), out, atol=1e-9, rtol=0)
    alone = model(desc[1:2, :3])  # unpadded, no mask
    torch.testing.assert_close(alone[0], out[1], atol=1e-9, rtol=0)
    perm = torch.randperm(6, generator=gen)
    torch.testing.assert_close(model(desc[:1, perm])[0], out[0], atol=1e-9, rtol=0)
    # the empty graph gives a finite vector: the CLS token through the layers
    assert torch.isfinite(out[2]).all()
    torch.testing.assert_close(model(desc[:1, :0])[0], out[2], atol=1e-9, rtol=0)


def test_gradients_finite_and_distinguishes_graphs():
    model = make().train()
    desc = torch.randn(2, 5, 16, dtype=torch.float64, requires_grad=True)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    out = model(desc, mask)
    (out[0] @ out[1]).backward()
    assert torch.isfinite(desc.grad).all() and desc.grad[0, 3:].abs().max() == 0
    assert (out[0] - out[1]).abs().max() > 1e-3
