"""Matchers: assignment sums, masking, empty graphs, invariances, adaptive depth."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
import torch.nn.functional as F

from sga.models import (
    LOG_ZERO,
    CosineMatcher,
    LightGlue3D,
    normalize_positions,
    sigmoid_log_double_softmax,
)

D = 16


def make(kind: str) -> torch.nn.Module:
    torch.manual_seed(0)
    if kind == "cosine":
        return CosineMatcher(D).double().eval()
    dustbins = "complement" if kind == "lightglue_complement" else "matchability"
    return LightGlue3D(D, layers=3, heads=2, dustbins=dustbins).double().eval()


def batch(b=3, m=5, n=7, seed=0):
    gen = torch.Generator().manual_seed(seed)
    g = dict(generator=gen, dtype=torch.float64)
    d0, d1 = torch.randn(b, m, D, **g), torch.randn(b, n, D, **g)
    p0, p1 = torch.randn(b, m, 3, **g), torch.randn(b, n, 3, **g)
    c0 = torch.tensor([m, 2, 0][:b])
    c1 = torch.tensor([n, 4, 3][:b])
    mask0 = torch.arange(m) < c0.view(-1, 1)
    mask1 = torch.arange(n) < c1.view(-1, 1)
    return d0, d1, p0, p1, mask0, mask1


KINDS = ["cosine", "lightglue", "lightglue_complement"]


def check_contract(la, mask0, mask1, atol=1e-9, exact=True):
    """Row/column sums of real rows/columns are 1 (`exact`) or at most 1
    (LightGlue's matchability dustbins); padding is log 0."""
    p = la.exp()
    rows = p[:, :-1, :].sum(-1)  # [B, M] over N+1
    cols = p[:, :, :-1].sum(-2)  # [B, N] over M+1
    for sums in (rows[mask0], cols[mask1]):
        if exact:
            torch.testing.assert_close(sums, torch.ones_like(sums), atol=atol, rtol=0)
        else:
            assert (sums <= 1 + atol).all()
    assert (la[:, :-1, :][~mask0] == LOG_ZERO).all()
    assert (la[:, :, :-1].transpose(1, 2)[~mask1] == LOG_ZERO).all()
    assert (la[:, -1, -1] == LOG_ZERO).all()
    assert torch.isfinite(la).all() and (la <= 1e-12).all()


@pytest.mark.parametrize("kind", KINDS)
def test_assignment_contract(kind):
    d0, d1, p0, p1, mask0, mask1 = batch()
    out = make(kind)(d0, d1, p0, p1, mask0, mask1)
    assert out["log_assignment"].shape == (3, 6, 8)
    check_contract(out["log_assignment"], mask0, mask1, exact=kind != "lightglue")
    assert (out["matchability0"][~mask0] == 0).all()
    assert (out["matchability1"][~mask1] == 0).all()


@pytest.mark.parametrize("kind", KINDS)
def test_padding_never_leaks(kind):
    model = make(kind)
    d0, d1, p0, p1, mask0, mask1 = batch()
    out = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
    junk = lambda t, m: torch.where(m.unsqueeze(-1), t, torch.randn_like(t) * 1e3)  # noqa: E731
    out2 = model(
        junk(d0, mask0), junk(d1, mask1), junk(p0, mask0), junk(p1, mask1), mask0, mask1
    )["log_assignment"]
    torch.testing.assert_close(out2, out, atol=1e-9, rtol=0)
    # every pair alone, unpadded, gives the same real block and dustbins
    for b in range(d0.shape[0]):
        m, n = int(mask0[b].sum()), int(mask1[b].sum())
        alone = model(
            d0[b : b + 1, :m], d1[b : b + 1, :n], p0[b : b + 1, :m], p1[b : b + 1, :n]
        )["log_assignment"][0]
        rows = list(range(m)) + [out.shape[1] - 1]
        cols = list(range(n)) + [out.shape[2] - 1]
        torch.testing.assert_close(out[b][rows][:, cols], alone, atol=1e-7, rtol=0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("m,n", [(0, 4), (4, 0), (0, 0), (1, 1)])
def test_empty_and_one_node_graphs(kind, m, n):
    model = make(kind).train()
    d0, d1, p0, p1, _, _ = batch(2, max(m, 1), max(n, 1))
    d0 = d0[:, :m].requires_grad_(True)
    d1 = d1[:, :n].requires_grad_(True)
    out = model(d0, d1, p0[:, :m], p1[:, :n])
    la = out["log_assignment"]
    assert la.shape == (2, m + 1, n + 1)
    mask0, mask1 = (
        torch.ones(2, m, dtype=torch.bool),
        torch.ones(2, n, dtype=torch.bool),
    )
    check_contract(la, mask0, mask1, exact=kind != "lightglue")
    if m and not n and kind != "lightglue":  # nothing to match: all in the dustbin
        torch.testing.assert_close(la[:, :-1, -1], torch.zeros(2, m, dtype=la.dtype))
    elif m and not n:  # LightGlue's dustbin is the node's own "unmatchable" score
        z0 = torch.logit(out["matchability0"].detach())
        torch.testing.assert_close(la[:, :-1, -1], F.logsigmoid(-z0))
    loss = la.clamp(min=-50).sum()
    for t in out.get("log_assignment_layers", []):
        loss = loss + t.clamp(min=-50).sum()
    loss.backward()
    for t in (d0, d1):
        assert t.grad is None or torch.isfinite(t.grad).all()


@pytest.mark.parametrize("kind", KINDS)
def test_permutation_equivariant(kind):
    model = make(kind)
    d0, d1, p0, p1, _, _ = batch(1)
    out = model(d0, d1, p0, p1)["log_assignment"]
    pi, pj = torch.randperm(5), torch.randperm(7)
    out2 = model(d0[:, pi], d1[:, pj], p0[:, pi], p1[:, pj])["log_assignment"]
    ri = torch.cat([pi, torch.tensor([5])])
    rj = torch.cat([pj, torch.tensor([7])])
    torch.testing.assert_close(out2, out[:, ri][:, :, rj], atol=1e-9, rtol=0)


def test_lightglue3d_translation_and_scale_invariant():
    model = make("lightglue")
    d0, d1, p0, p1, mask0, mask1 = batch()
    out = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
    t0, t1 = (
        torch.randn(3, 1, 3, dtype=torch.float64),
        torch.randn(3, 1, 3, dtype=torch.float64),
    )
    moved = model(d0, d1, 3 * p0 + t0, 3 * p1 + t1, mask0, mask1)["log_assignment"]
    torch.testing.assert_close(moved, out, atol=1e-8, rtol=0)
    q0, q1 = normalize_positions(p0, p1, mask0, mask1)
    r = torch.maximum(q0.norm(dim=-1).amax(-1), q1.norm(dim=-1).amax(-1))
    torch.testing.assert_close(r[:2], torch.ones(2, dtype=r.dtype))  # pair scale = 1


def test_lightglue3d_layers_and_adaptive_depth():
    model = make("lightglue")
    d0, d1, p0, p1, mask0, mask1 = batch()
    base = model(d0, d1, p0, p1, mask0, mask1)
    assert "log_assignment_layers" not in base and base["stop_layer"] == 3
    deep = model(d0, d1, p0, p1, mask0, mask1, return_layers=True)
    assert len(deep["log_assignment_layers"]) == 3
    torch.testing.assert_close(
        deep["log_assignment_layers"][-1], base["log_assignment"]
    )
    for la in deep["log_assignment_layers"]:
        check_contract(la, mask0, mask1, exact=False)
    model.adaptive_depth, model.depth_confidence = True, 1.0  # can never stop
    same = model(d0, d1, p0, p1, mask0, mask1)
    assert same["stop_layer"] == 3
    torch.testing.assert_close(
        same["log_assignment"], base["log_assignment"], atol=0, rtol=0
    )
    model.depth_confidence = -1e-3  # always stops after the first layer
    early = model(d0, d1, p0, p1, mask0, mask1)
    assert early["stop_layer"] == 1
    torch.testing.assert_close(
        early["log_assignment"], deep["log_assignment_layers"][0]
    )
    model.train()
    tr = model(d0, d1, p0, p1, mask0, mask1)
    assert tr["stop_layer"] == 3 and len(tr["confidence_logits"]) == 2


def lightglue_dense(sim, z0, z1, mask0, mask1):
    """LightGlue's `sigmoid_log_double_softmax`, entry by entry over the real
    nodes of each pair (float64; padded entries log 0)."""
    b, m, n = sim.shape
    out = torch.full((b, m + 1, n + 1), LOG_ZERO, dtype=torch.float64)
    for k in range(b):
        rows = [i for i in range(m) if mask0[k, i]]
        cols = [j for j in range(n) if mask1[k, j]]
        for i in rows:
            for j in cols:
                row = torch.stack([sim[k, i, c] for c in cols])
                col = torch.stack([sim[k, r, j] for r in rows])
                out[k, i, j] = (
                    sim[k, i, j]
                    - torch.logsumexp(row, 0)
                    + sim[k, i, j]
                    - torch.logsumexp(col, 0)
                    + F.logsigmoid(z0[k, i])
                    + F.logsigmoid(z1[k, j])
                )
            out[k, i, n] = F.logsigmoid(-z0[k, i])
        for j in cols:
            out[k, m, j] = F.logsigmoid(-z1[k, j])
    return out


def test_sigmoid_double_softmax_is_lightglue():
    """Default dustbins: LightGlue's formula exactly; complement: same interior,
    dustbins that hold LightGlue's mass plus the deficit (never less)."""
    gen = torch.Generator().manual_seed(0)
    sim = torch.randn(3, 4, 6, generator=gen, dtype=torch.float64) * 3
    z0 = torch.randn(3, 4, generator=gen, dtype=torch.float64)
    z1 = torch.randn(3, 6, generator=gen, dtype=torch.float64)
    mask0 = torch.arange(4) < torch.tensor([[4], [2], [0]])
    mask1 = torch.arange(6) < torch.tensor([[6], [5], [3]])
    ref = lightglue_dense(sim, z0, z1, mask0, mask1)
    la = sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1)
    torch.testing.assert_close(la, ref, atol=1e-9, rtol=0)
    check_contract(la, mask0, mask1, exact=False)
    comp = sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, "complement")
    torch.testing.assert_close(comp[:, :-1, :-1], ref[:, :-1, :-1], atol=1e-9, rtol=0)
    assert (comp[:, :-1, -1][mask0] >= ref[:, :-1, -1][mask0] - 1e-12).all()
    assert (comp[:, -1, :-1][mask1] >= ref[:, -1, :-1][mask1] - 1e-12).all()
    check_contract(comp, mask0, mask1)
    with pytest.raises(ValueError, match="dustbins must be one of"):
        sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, "softmax")
    with pytest.raises(ValueError, match="dustbins must be one of"):
        LightGlue3D(D, layers=1, heads=2, dustbins="complment")


def test_matchability_dustbin_trains_z_with_its_own_gradient():
    """The NLL of an unmatched node reaches its matchability logit directly:
    d(-log sig(-z_i))/dz_i = sig(z_i), with no path through the interior."""
    gen = torch.Generator().manual_seed(1)
    sim = torch.randn(1, 3, 4, generator=gen, dtype=torch.float64)
    z0 = torch.randn(1, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    z1 = torch.randn(1, 4, generator=gen, dtype=torch.float64, requires_grad=True)
    ones0, ones1 = (
        torch.ones(1, 3, dtype=torch.bool),
        torch.ones(1, 4, dtype=torch.bool),
    )
    (-sigmoid_log_double_softmax(sim, z0, z1, ones0, ones1)[0, 1, -1]).backward()
    expected = torch.zeros(1, 3, dtype=torch.float64)
    expected[0, 1] = torch.sigmoid(z0[0, 1].detach())
    torch.testing.assert_close(z0.grad, expected)
    assert (z1.grad == 0).all()  # the complement form would push every z1_j too
    z0.grad = z1.grad = None
    la = sigmoid_log_double_softmax(sim, z0, z1, ones0, ones1, "complement")
    (-la[0, 1, -1]).backward()
    assert (z1.grad != 0).any()


def test_cosine_matcher_sim_and_temperature():
    model = make("cosine").train()
    d0, d1, p0, p1, mask0, mask1 = batch()
    out = model(d0, d1, None, None, mask0, mask1)
    cos = F.normalize(d0, dim=-1) @ F.normalize(d1, dim=-1).transpose(1, 2)
    valid = mask0[..., None] & mask1[:, None]
    torch.testing.assert_close(out["sim"][valid], (model.scale * cos)[valid])
    torch.testing.assert_close(model.scale, torch.tensor(1 / 0.07, dtype=torch.float64))
    out["log_assignment"][:, :-1, :-1].clamp(min=-30).sum().backward()
    assert model.log_scale.grad is not None and model.dustbin.grad is not None
    with pytest.raises(ValueError):
        model(d0[..., :3], d1[..., :3])


def test_inference_fusion_equals_training_path():
    model = make("lightglue")
    d0, d1, p0, p1, mask0, mask1 = batch()
    ref = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]  # autograd path
    with torch.no_grad():
        fused = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
    torch.testing.assert_close(fused, ref, atol=1e-9, rtol=0)
    with torch.no_grad():  # a weight update invalidates the folded weights
        model.self_blocks[0].out_proj.weight.add_(0.5)
        changed = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
    ref2 = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
    assert (changed - ref).abs().max() > 1e-6
    torch.testing.assert_close(changed, ref2, atol=1e-9, rtol=0)
    model.float()  # new storage and dtype: folded again
    with torch.no_grad():
        f32 = model(d0.float(), d1.float(), p0.float(), p1.float(), mask0, mask1)
    torch.testing.assert_close(f32["log_assignment"].double(), ref2, atol=1e-4, rtol=0)


def test_fp32_inference_on_packed_weights_equals_the_training_path(monkeypatch):
    """fp32 inference runs the projections on oneDNN's prepacked weights (where
    oneDNN runs): the autograd path's scores to fp32 rounding, packed again
    after a weight update (no_grad and inference mode), and the plain products
    where oneDNN does not run."""
    from sga.nn import linear as onednn

    torch.manual_seed(0)
    model = LightGlue3D(D, layers=3, heads=2).eval()
    d0, d1, p0, p1, mask0, mask1 = (t.float() if t.is_floating_point() else t
                                    for t in batch())  # fmt: skip

    def scores(mode):
        with mode():
            return model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]

    ref = scores(torch.enable_grad).detach()  # autograd: plain products
    fast = scores(torch.no_grad)
    torch.testing.assert_close(fast, ref, atol=1e-4, rtol=1e-5)
    packed = model.self_blocks[0].Wqkv._packed_cache is not None
    assert packed == onednn._onednn_linear()
    with torch.no_grad():  # a weight update: packed again
        model.cross_blocks[1].to_qkv.weight.add_(0.25)
        model.self_blocks[2].ffn[0].weight.mul_(1.5)  # the folded first layer
    ref2 = scores(torch.enable_grad).detach()
    assert (ref2 - ref).abs().max() > 1e-3
    for mode in (torch.no_grad, torch.inference_mode):
        torch.testing.assert_close(scores(mode), ref2, atol=1e-4, rtol=1e-5)
    copied = copy.deepcopy(model)  # the packed caches are not copied
    pickle.loads(pickle.dumps(model))
    torch.testing.assert_close(copied(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
                               .detach(), ref2, atol=1e-4, rtol=1e-5)  # fmt: skip
    model.self_blocks[0].Wqkv.weight.data.mul_(0.5)  # unseen by the version counter
    ref3 = scores(torch.enable_grad).detach()  # a training forward drops the caches
    torch.testing.assert_close(scores(torch.no_grad), ref3, atol=1e-4, rtol=1e-5)
    monkeypatch.setattr(torch.backends.mkldnn, "enabled", False)
    torch.testing.assert_close(scores(torch.no_grad), ref3, atol=1e-4, rtol=1e-5)
    monkeypatch.setattr(onednn, "_onednn_linear", lambda: False)
    torch.testing.assert_close(scores(torch.no_grad), ref3, atol=1e-4, rtol=1e-5)


def test_onednn_products_at_the_edges():
    """oneDNN's training products: no rows, an in-place op on the output, and a
    second derivative refused (not silently zero)."""
    from sga.nn.linear import Linear, linear

    torch.manual_seed(0)
    lin = Linear(8, 5)
    for rows in (0, 1, 16, 17, 257):
        x = torch.randn(rows, 8, requires_grad=True)
        w = torch.randn(5, 8, requires_grad=True)
        y = linear(x, w)
        y.add_(1.0).relu_().sum().backward()  # in place, as nn.ReLU(inplace=True)
        ref_x, ref_w = x.detach().requires_grad_(), w.detach().requires_grad_()
        F.linear(ref_x, ref_w).add(1.0).relu().sum().backward()
        torch.testing.assert_close(w.grad, ref_w.grad, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(x.grad, ref_x.grad, atol=1e-4, rtol=1e-4)
        assert lin(x).shape == (rows, 5)
    x = torch.randn(4, 8, requires_grad=True)
    (g,) = torch.autograd.grad(lin(x).square().sum(), x, create_graph=True)
    if _onednn_runs():
        with pytest.raises(RuntimeError):
            g.square().sum().backward()


def _onednn_runs() -> bool:
    from sga.nn import linear as onednn

    return onednn._onednn_linear()


def test_fp32_training_on_onednn_has_the_plain_products_gradients(
    monkeypatch, onednn_calls
):
    """fp32 training runs sga's linear layers on oneDNN in both passes (where
    oneDNN runs): the loss and every gradient of the plain products, to fp32
    rounding."""
    from sga.nn import linear as onednn

    torch.manual_seed(0)
    model = LightGlue3D(D, layers=3, heads=2).train()
    d0, d1, p0, p1, mask0, mask1 = (t.float() if t.is_floating_point() else t
                                    for t in batch())  # fmt: skip

    def loss_and_grads():
        model.zero_grad(set_to_none=True)
        torch.manual_seed(1)  # the same dropout
        la = model(d0, d1, p0, p1, mask0, mask1)["log_assignment"]
        loss = -la.clamp(min=-30).mean()
        loss.backward()
        return loss.detach(), [p.grad for p in model.parameters()]

    loss, grads = loss_and_grads()
    assert bool(onednn_calls) == onednn._onednn_linear()
    monkeypatch.setattr(onednn, "_onednn_linear", lambda: False)
    ref, ref_grads = loss_and_grads()
    torch.testing.assert_close(loss, ref, atol=1e-5, rtol=1e-5)
    assert sum(g is not None for g in grads) > 20
    for g, r in zip(grads, ref_grads, strict=True):
        assert (g is None) == (r is None)
        if g is not None:
            torch.testing.assert_close(g, r, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("prior", [False, True])
def test_lightglue3d_bfloat16_inference_keeps_the_contract(prior):
    torch.manual_seed(0)
    opts = {"zero_shot_prior": prior}
    model = LightGlue3D(32, layers=3, heads=2, **opts).eval()
    gen = torch.Generator().manual_seed(1)
    d0, d1 = torch.randn(3, 5, 32, generator=gen), torch.randn(3, 7, 32, generator=gen)
    p0, p1 = torch.randn(3, 5, 3, generator=gen), torch.randn(3, 7, 3, generator=gen)
    mask0 = torch.arange(5) < torch.tensor([[5], [2], [0]])
    mask1 = torch.arange(7) < torch.tensor([[7], [4], [3]])
    kw = {"prior": torch.rand(3, 5, 7, generator=gen)} if prior else {}
    with torch.no_grad():
        ref = model(d0, d1, p0, p1, mask0, mask1, **kw)
    fast = LightGlue3D(32, layers=3, heads=2, **opts).eval()
    fast.load_state_dict(model.state_dict())
    fast.to(torch.bfloat16)
    with torch.inference_mode():  # float32 inputs are cast; scores come back fp32
        out = fast(d0, d1, p0, p1, mask0, mask1, **kw)
    la = out["log_assignment"]
    assert la.dtype == torch.float32 and out["sim"].dtype == torch.float32
    assert out["desc0"].dtype == torch.bfloat16
    check_contract(la, mask0, mask1, atol=1e-5, exact=False)
    err = (la.exp() - ref["log_assignment"].exp()).abs().max()
    assert 0 < err < 0.05  # bf16 differs, but only by rounding


@pytest.mark.parametrize("grad", [True, False])
def test_lightglue3d_under_bf16_autocast(grad):
    """Mixed precision (Lightning's ``precision="bf16-mixed"``): fp32 weights,
    autocast on, in training and in validation (no grad: the fused inference
    path, whose in-place products autocast does not cast, must step aside)."""
    torch.manual_seed(0)
    model = LightGlue3D(32, layers=3, heads=2, zero_shot_prior=True).eval()
    gen = torch.Generator().manual_seed(1)
    d0, d1 = torch.randn(3, 5, 32, generator=gen), torch.randn(3, 7, 32, generator=gen)
    p0, p1 = torch.randn(3, 5, 3, generator=gen), torch.randn(3, 7, 3, generator=gen)
    mask0 = torch.arange(5) < torch.tensor([[5], [2], [0]])
    mask1 = torch.arange(7) < torch.tensor([[7], [4], [3]])
    prior = torch.rand(3, 5, 7, generator=gen)
    with torch.no_grad():
        ref = model(d0, d1, p0, p1, mask0, mask1, prior=prior)["log_assignment"]
    with torch.set_grad_enabled(grad), torch.autocast("cpu", dtype=torch.bfloat16):
        la = model(d0, d1, p0, p1, mask0, mask1, prior=prior)["log_assignment"]
    assert la.dtype == torch.float32
    check_contract(la, mask0, mask1, atol=1e-5, exact=False)
    err = (la.exp() - ref.exp()).abs().max()
    assert 0 < err < 0.05  # bf16 differs, but only by rounding
    if grad:
        la[:, :-1, :-1].clamp(min=-30).sum().backward()
        assert all(
            p.grad is None or p.grad.dtype == torch.float32 for p in model.parameters()
        )


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_lightglue3d_built_under_inference_mode_sees_weight_updates(dtype):
    torch.manual_seed(0)
    other = LightGlue3D(D, layers=2, heads=2).eval()
    ref = LightGlue3D(D, layers=2, heads=2).eval()
    ref.load_state_dict(other.state_dict())
    ref.to(dtype)
    d0, d1, p0, p1, mask0, mask1 = batch()
    x = (d0.float(), d1.float(), p0, p1, mask0, mask1)
    with torch.no_grad():
        want = ref(*x)["log_assignment"]
    with torch.inference_mode():  # parameters without version counters
        model = LightGlue3D(D, layers=2, heads=2).eval().to(dtype)
        check_contract(
            model(*x)["log_assignment"], mask0, mask1, atol=1e-5, exact=False
        )
        model.load_state_dict(other.state_dict())  # in place: no cache may go stale
        got = model(*x)["log_assignment"]
    diff = (got.exp() - want.exp()).abs().max()  # unfused vs fused: rounding only
    assert diff < (1e-5 if dtype == torch.float32 else 0.05), diff


def test_zero_shot_prior_adds_its_scaled_cosine_to_every_head():
    torch.manual_seed(0)
    m = LightGlue3D(D, layers=3, heads=2, zero_shot_prior=True, prior_init=4.0)
    m = m.double().eval()
    d0, d1, p0, p1, mask0, mask1 = batch()
    prior = torch.rand(d0.shape[0], d0.shape[1], d1.shape[1], dtype=torch.float64)
    out = m(d0, d1, p0, p1, mask0, mask1, prior=prior, return_layers=True)
    ref = m(d0, d1, p0, p1, mask0, mask1, prior=torch.zeros_like(prior))
    valid = mask0.unsqueeze(-1) & mask1.unsqueeze(-2)
    want = (ref["sim"] + 4.0 * prior.float()).masked_fill(~valid, 0.0)
    torch.testing.assert_close(out["sim"], want.to(out["sim"].dtype))
    for la in out["log_assignment_layers"]:
        check_contract(la, mask0, mask1, atol=1e-5, exact=False)
    assert not torch.allclose(out["log_assignment"], ref["log_assignment"])
    # the scale is learned
    m.train()
    o = m(d0, d1, p0, p1, mask0, mask1, prior=prior)
    o["log_assignment"][:, :-1, :-1].exp().sum().backward()
    assert m.prior_log_scale.grad is not None and m.prior_log_scale.grad != 0


def test_zero_shot_prior_is_required_exactly_when_on():
    d0, d1, p0, p1, mask0, mask1 = batch()
    prior = torch.rand(d0.shape[0], d0.shape[1], d1.shape[1], dtype=torch.float64)
    on = LightGlue3D(D, layers=2, heads=2, zero_shot_prior=True).double().eval()
    off = LightGlue3D(D, layers=2, heads=2).double().eval()
    assert off.prior_log_scale is None
    with pytest.raises(ValueError, match="needs prior of shape"):
        on(d0, d1, p0, p1, mask0, mask1)
    with pytest.raises(ValueError, match="needs prior of shape"):
        on(d0, d1, p0, p1, mask0, mask1, prior=prior[:, :, :-1])
    with pytest.raises(ValueError, match="non-finite"):
        on(d0, d1, p0, p1, mask0, mask1, prior=prior * float("nan"))
    with pytest.raises(ValueError, match="zero_shot_prior is off"):
        off(d0, d1, p0, p1, mask0, mask1, prior=prior)
    with pytest.raises(ValueError, match="prior_init"):
        LightGlue3D(D, layers=2, heads=2, zero_shot_prior=True, prior_init=0.0)


def test_blockwise_inference_assignment_equals_the_plain_formulas(monkeypatch):
    """Large no-grad problems are assembled in row blocks; same numbers."""
    import sga.models.assignment as mm

    g = torch.Generator().manual_seed(0)
    for b, m, n in ((1, 37, 53), (3, 20, 9), (2, 1, 40)):
        sim = torch.randn(b, m, n, generator=g) * 4
        z0, z1 = torch.randn(b, m, generator=g), torch.randn(b, n, generator=g)
        mask0 = torch.rand(b, m, generator=g) > 0.2
        mask1 = torch.rand(b, n, generator=g) > 0.2
        bins = torch.randn(b, generator=g), torch.randn(b, generator=g)
        with torch.no_grad():
            plain = (
                mm.sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1),
                mm.sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, "complement"),
                mm.dual_softmax_with_dustbin(sim, *bins, mask0, mask1),
            )
            monkeypatch.setattr(mm, "BLOCKWISE_MIN_ENTRIES", 0)
            monkeypatch.setattr(mm, "_BLOCK_ENTRIES", 3 * n)  # several blocks
            block = (
                mm.sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1),
                mm.sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, "complement"),
                mm.dual_softmax_with_dustbin(sim, *bins, mask0, mask1),
            )
            monkeypatch.undo()
        for p, q in zip(plain, block):
            assert q.shape == (b, m + 1, n + 1)
            # interior in log space; dustbins (log(1 - sum), ill-conditioned near
            # a sum of 1) as probabilities: float32 sums in another order
            torch.testing.assert_close(q[:, :m, :n], p[:, :m, :n], atol=2e-5, rtol=1e-5)
            torch.testing.assert_close(q.exp(), p.exp(), atol=1e-5, rtol=1e-4)
    # with a gradient the plain path runs whatever the size
    monkeypatch.setattr(mm, "BLOCKWISE_MIN_ENTRIES", 0)
    sim = torch.randn(1, 5, 6, requires_grad=True)
    la = mm.sigmoid_log_double_softmax(
        sim,
        torch.zeros(1, 5),
        torch.zeros(1, 6),
        mask0[:1, :5] | True,
        mask1[:1, :6] | True,
    )
    la.exp()[:, :-1, :-1].sum().backward()
    assert sim.grad is not None


def test_cosine_matcher_dustbins_fixed_or_learned():
    """learn_dustbin=False keeps the thresholds as a buffer (same state-dict key,
    so checkpoints of either kind load into the other)."""
    fixed, learned = CosineMatcher(D, learn_dustbin=False), CosineMatcher(D)
    names = {n for n, _ in fixed.named_parameters()}
    assert "dustbin" not in names and "dustbin" in dict(learned.named_parameters())
    assert fixed.state_dict().keys() == learned.state_dict().keys()
    fixed.load_state_dict(learned.state_dict())
    torch.testing.assert_close(fixed.dustbin, torch.full((2,), 0.5))


def pruning_model(layers: int = 3) -> LightGlue3D:
    """A LightGlue3D whose token heads are always confident, with pruning on: a
    node is then dropped wherever its matchability is at most 0.5."""
    torch.manual_seed(0)
    model = LightGlue3D(D, layers=layers, heads=2).double().eval()
    for head in model.token_confidence:
        torch.nn.init.constant_(head.token.bias, 10.0)
    model.point_pruning, model.width_confidence = True, 0.5
    return model


def test_point_pruning_that_never_fires_changes_nothing():
    model = make("lightglue")
    d0, d1, p0, p1, mask0, mask1 = batch()
    base = model(d0, d1, p0, p1, mask0, mask1)
    model.point_pruning, model.width_confidence = True, 1.0  # sig(z) <= 0: never
    same = model(d0, d1, p0, p1, mask0, mask1)
    torch.testing.assert_close(
        same["log_assignment"], base["log_assignment"], atol=0, rtol=0
    )
    assert not same["pruned0"].any() and not same["pruned1"].any()
    model.train()  # training never prunes (every node is supervised)
    assert "pruned0" not in model(d0, d1, p0, p1, mask0, mask1)


def test_pruned_nodes_are_unmatched_and_a_batch_prunes_as_its_pairs_alone():
    model = pruning_model()
    d0, d1, p0, p1, mask0, mask1 = batch(n=9, seed=1)
    out = model(d0, d1, p0, p1, mask0, mask1)
    la, gone0, gone1 = out["log_assignment"], out["pruned0"], out["pruned1"]
    assert 0 < int(gone0.sum() + gone1.sum()) < int(mask0.sum() + mask1.sum())
    assert not (gone0 & ~mask0).any() and not (gone1 & ~mask1).any()
    check_contract(la, mask0, mask1, exact=False)
    m, n = d0.shape[1], d1.shape[1]
    assert (la[:, :m, :n][gone0] == LOG_ZERO).all()  # no match for a pruned node
    assert (la[:, :m, :n].transpose(1, 2)[gone1] == LOG_ZERO).all()
    torch.testing.assert_close(  # its dustbin: log sig(-z) at the layer it left
        la[:, :m, n][gone0], torch.log1p(-out["matchability0"][gone0])
    )
    assert (out["matchability0"][gone0] <= 0.5).all()
    for k in range(d0.shape[0]):
        i, j = int(mask0[k].sum()), int(mask1[k].sum())
        alone = model(d0[k : k + 1, :i], d1[k : k + 1, :j], p0[k : k + 1, :i],
                      p1[k : k + 1, :j])  # fmt: skip
        assert torch.equal(alone["pruned0"][0], gone0[k, :i])
        assert torch.equal(alone["pruned1"][0], gone1[k, :j])
        rows = torch.cat([torch.arange(i), torch.tensor([m])])
        cols = torch.cat([torch.arange(j), torch.tensor([n])])
        torch.testing.assert_close(
            la[k][rows][:, cols], alone["log_assignment"][0], atol=1e-10, rtol=0
        )
        torch.testing.assert_close(out["desc1"][k, :j], alone["desc1"][0])


def test_pruning_equals_a_dense_run_without_the_pruned_nodes():
    """Two layers: nodes pruned after the first leave the second layer and the
    assignment; the kept nodes' result equals the blocks run on them alone."""
    model = pruning_model(layers=2)
    d0, d1, p0, p1, _, _ = batch(b=1, n=9, seed=2)
    out = model(d0, d1, p0, p1)
    keep0, keep1 = ~out["pruned0"][0], ~out["pruned1"][0]
    assert 0 < int(keep1.sum()) < 9 or 0 < int(keep0.sum()) < 5
    with torch.no_grad():
        q0, q1 = normalize_positions(p0, p1, *(torch.ones_like(d[..., 0]).bool()
                                               for d in (d0, d1)))  # fmt: skip
        e0, e1 = model.posenc(q0), model.posenc(q1)
        x0, x1 = model.self_blocks[0](d0, d1, e0, e1)
        x0, x1 = model.cross_blocks[0](x0, x1)
        x0, x1 = x0[:, keep0], x1[:, keep1]
        x0, x1 = model.self_blocks[1](x0, x1, e0[..., keep0, :], e1[..., keep1, :])
        x0, x1 = model.cross_blocks[1](x0, x1)
        ones0, ones1 = (torch.ones(x.shape[:2], dtype=torch.bool) for x in (x0, x1))
        ref = model.log_assignment[1](x0, x1, ones0, ones1)[0][0]
    la = out["log_assignment"][0]
    rows = torch.cat([keep0.nonzero().squeeze(1), torch.tensor([5])])
    cols = torch.cat([keep1.nonzero().squeeze(1), torch.tensor([9])])
    torch.testing.assert_close(la[rows][:, cols][:-1], ref[:-1], atol=1e-10, rtol=0)
    torch.testing.assert_close(la[rows][:, cols][-1, :-1], ref[-1, :-1])


def test_pruning_every_node_stops_and_matches_nothing():
    model = pruning_model()
    model.width_confidence = 0.0  # every confident node goes
    d0, d1, p0, p1, mask0, mask1 = batch()
    out = model(d0, d1, p0, p1, mask0, mask1)
    assert out["stop_layer"] == 1
    assert torch.equal(out["pruned0"], mask0) and torch.equal(out["pruned1"], mask1)
    m, n = d0.shape[1], d1.shape[1]
    assert (out["log_assignment"][:, :m, :n] == LOG_ZERO).all()
    check_contract(out["log_assignment"], mask0, mask1, exact=False)
