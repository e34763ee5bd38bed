"""Tiny learning checks: encoder + matcher + loss overfit a toy matching batch."""

from __future__ import annotations

import pytest
import torch

from sga.data import knn_edges
from sga.losses import AssignmentNLLLoss, InfoNCELoss
from sga.models import CosineMatcher, DGSAEncoder, LightGlue3D

DV, DT = 16, 8


def toy_batch(b: int = 8, n: int = 10, m: int = 6, seed: int = 0) -> dict:
    """Graph 0 = 5 noisy, rigidly moved nodes of graph 1 + 1 distractor."""
    gen = torch.Generator().manual_seed(seed)
    out = {
        k: []
        for k in (
            "pos0",
            "pos1",
            "vl0",
            "vl1",
            "text0",
            "text1",
            "size0",
            "size1",
            "ei0",
            "ei1",
            "matches0",
        )
    }
    for i in range(b):
        pos1 = torch.rand(n, 3, generator=gen) * 4
        vl1, text1 = (
            torch.randn(n, DV, generator=gen),
            torch.randn(n, DT, generator=gen),
        )
        size1 = torch.rand(n, 3, generator=gen)
        idx = torch.randperm(n, generator=gen)[: m - 1]
        q, _ = torch.linalg.qr(torch.randn(3, 3, generator=gen))
        pos0 = torch.cat([pos1[idx] @ q.T + 1.0, torch.rand(1, 3, generator=gen) * 4])
        noise = lambda t: t + 0.8 * torch.randn(t.shape, generator=gen)  # noqa: E731
        vl0 = noise(torch.cat([vl1[idx], torch.randn(1, DV, generator=gen)]))
        text0 = noise(torch.cat([text1[idx], torch.randn(1, DT, generator=gen)]))
        size0 = torch.cat([size1[idx], torch.rand(1, 3, generator=gen)])
        for k, v in dict(
            pos0=pos0,
            pos1=pos1,
            vl0=vl0,
            vl1=vl1,
            text0=text0,
            text1=text1,
            size0=size0,
            size1=size1,
        ).items():
            out[k].append(v)
        out["ei0"].append(knn_edges(pos0, 4, None) + i * m)
        out["ei1"].append(knn_edges(pos1, 4, None) + i * n)
        out["matches0"].append(torch.cat([idx, torch.tensor([-1])]))
    flat = {
        k: torch.cat(v, dim=-1 if k.startswith("ei") else 0) for k, v in out.items()
    }
    flat["matches0"] = flat["matches0"].view(b, m)
    flat["b"], flat["m"], flat["n"] = b, m, n
    return flat


def run(encoder, matcher, loss_fn, data, steps: int, lr: float) -> list[float]:
    params = list(encoder.parameters()) + list(matcher.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    b, m, n = data["b"], data["m"], data["n"]
    mask0, mask1 = (
        torch.ones(b, m, dtype=torch.bool),
        torch.ones(b, n, dtype=torch.bool),
    )
    losses = []
    for _ in range(steps):
        d0 = encoder(
            data["pos0"], data["ei0"], data["vl0"], data["text0"], data["size0"]
        )
        d1 = encoder(
            data["pos1"], data["ei1"], data["vl1"], data["text1"], data["size1"]
        )
        out = matcher(
            d0.view(b, m, -1),
            d1.view(b, n, -1),
            data["pos0"].view(b, m, 3),
            data["pos1"].view(b, n, 3),
            mask0,
            mask1,
        )
        loss = loss_fn(out, data["matches0"], mask0, mask1)["total"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


def encoder() -> DGSAEncoder:
    return DGSAEncoder(
        vl_dim=DV,
        text_dim=DT,
        width=32,
        out_dim=32,
        heads=4,
        layers=2,
        dropout=0.0,
        size_hidden=8,
    )


@pytest.mark.parametrize("kind", ["cosine", "lightglue"])
def test_loss_drops_on_toy_batch(kind):
    torch.manual_seed(0)
    data = toy_batch()
    if kind == "cosine":
        matcher, loss_fn = CosineMatcher(32), InfoNCELoss()
    else:
        matcher, loss_fn = LightGlue3D(32, layers=2, heads=2), AssignmentNLLLoss()
    # LightGlue's dustbins need the matchability head to learn which nodes are
    # unmatched (z -> -inf), not only a low interior mass: slower on this toy
    steps = 40 if kind == "cosine" else 80
    losses = run(encoder(), matcher, loss_fn, data, steps=steps, lr=3e-3)
    assert all(map(lambda v: v == v, losses))  # no NaN
    assert losses[-1] < 0.1 * losses[0], losses
