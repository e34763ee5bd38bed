"""Losses: hand-computed values, ~0 for perfect predictions, finite gradients,
many-to-one ground truth, padding."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from sga.losses import AssignmentNLLLoss, InfoNCELoss, TripletLoss, gt_assignment
from sga.models import dual_softmax_with_dustbin, sigmoid_log_double_softmax

# pair 0: rows 0,1 -> column 2 (many-to-one), row 2 -> 0, row 3 unmatched, padded row 4
# pair 1: row 0 -> 1, rows 1.. padded; columns 3, 4 padded
MATCHES0 = torch.tensor([[2, 2, 0, -1, -1], [1, -1, -1, -1, -1]])
MASK0 = torch.tensor([[1, 1, 1, 1, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
MASK1 = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0]], dtype=torch.bool)


def perfect_output(big: float = 60.0) -> dict:
    """Assignment and similarities that put all mass on the ground truth."""
    pos, un0, un1 = gt_assignment(MATCHES0, MASK0, MASK1)
    sim = torch.where(pos, big, -big).double()
    z0 = torch.where(un0, -big, big).double()
    z1 = torch.where(un1, -big, big).double()
    la = sigmoid_log_double_softmax(sim, z0, z1, MASK0, MASK1)
    return {"log_assignment": la, "sim": sim, "log_assignment_layers": [la, la]}


def random_output(seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    sim = torch.randn(2, 5, 5, generator=gen, dtype=torch.float64).requires_grad_(True)
    z0 = torch.randn(2, 5, generator=gen, dtype=torch.float64).requires_grad_(True)
    z1 = torch.randn(2, 5, generator=gen, dtype=torch.float64).requires_grad_(True)
    la = sigmoid_log_double_softmax(sim, z0, z1, MASK0, MASK1)
    return {"log_assignment": la, "sim": sim, "leaves": (sim, z0, z1)}


def test_gt_assignment():
    pos, un0, un1 = gt_assignment(MATCHES0, MASK0, MASK1)
    assert pos[0].nonzero().tolist() == [[0, 2], [1, 2], [2, 0]]
    assert pos[1].nonzero().tolist() == [[0, 1]]
    assert un0.tolist() == [[0, 0, 0, 1, 0], [0, 0, 0, 0, 0]]
    assert un1.tolist() == [[0, 1, 0, 1, 1], [1, 0, 1, 0, 0]]


@pytest.mark.parametrize("loss", [AssignmentNLLLoss(), InfoNCELoss()])
def test_perfect_prediction_is_near_zero(loss):
    out = loss(perfect_output(), MATCHES0, MASK0, MASK1)
    assert out["total"].shape == (2,)
    assert out["total"].abs().max() < 1e-6


def test_nll_many_to_one_without_correction_costs_log2():
    out = AssignmentNLLLoss(share_columns=False)(
        perfect_output(), MATCHES0, MASK0, MASK1
    )
    # rows 0, 1 share column 2: each gets 1/2, 3 positives, balancing 0.5
    want = 0.5 * (2 * math.log(2) / 3)
    assert abs(float(out["nll_pos"][0]) - 2 * math.log(2) / 3) < 1e-6
    assert abs(float(out["total"][0]) - want) < 1e-6


def test_nll_hand_computed():
    la = random_output()["log_assignment"].detach()
    out = AssignmentNLLLoss(nll_balancing=0.3)(
        {"log_assignment": la}, MATCHES0, MASK0, MASK1
    )
    # pair 0: positives (0,2) (1,2) with k=2, (2,0); negatives row 3, cols 1, 3, 4
    pos = -(la[0, 0, 2] + math.log(2) + la[0, 1, 2] + math.log(2) + la[0, 2, 0]) / 3
    neg = -(la[0, 3, 5] + la[0, 5, 1] + la[0, 5, 3] + la[0, 5, 4]) / 4
    torch.testing.assert_close(out["total"][0], 0.3 * pos + 0.7 * neg)
    pos1 = -la[1, 0, 1]
    neg1 = -(la[1, 5, 0] + la[1, 5, 2]) / 2
    torch.testing.assert_close(out["total"][1], 0.3 * pos1 + 0.7 * neg1)


def test_infonce_hand_computed_many_to_one():
    sim = random_output()["sim"].detach()
    out = InfoNCELoss()({"sim": sim}, MATCHES0, MASK0, MASK1)
    s = sim[0, :4, :5]  # real block of pair 0
    row = (
        -(
            F.log_softmax(s[0], 0)[2]
            + F.log_softmax(s[1], 0)[2]
            + F.log_softmax(s[2], 0)[0]
        )
        / 3
    )
    col_lp = F.log_softmax(s, 0)
    col = -(torch.logsumexp(col_lp[[0, 1], 2], 0) + col_lp[2, 0]) / 2
    torch.testing.assert_close(out["infonce_row"][0], row)
    torch.testing.assert_close(out["infonce_col"][0], col)
    torch.testing.assert_close(out["total"][0], (row + col) / 2)
    s1 = sim[1, :1, :3]
    r1 = -F.log_softmax(s1[0], 0)[1]
    torch.testing.assert_close(out["infonce_row"][1], r1)
    torch.testing.assert_close(out["infonce_col"][1], -F.log_softmax(s1, 0)[0, 1])
    # a fixed temperature divides the logits
    half = InfoNCELoss(temperature=0.5)({"sim": sim}, MATCHES0, MASK0, MASK1)
    twice = InfoNCELoss()({"sim": 2 * sim}, MATCHES0, MASK0, MASK1)
    torch.testing.assert_close(half["total"], twice["total"])


@pytest.mark.parametrize(
    "loss",
    [AssignmentNLLLoss(), InfoNCELoss(), InfoNCELoss(0.1, True, assignment_weight=1.0)],
)
def test_padding_ignored_and_gradients_finite(loss):
    out = random_output()
    res = loss(out, MATCHES0, MASK0, MASK1)
    res["total"].sum().backward()
    sim, z0, z1 = out["leaves"]
    assert sim.grad is not None  # InfoNCE alone never sees the matchability z
    for t in out["leaves"]:
        assert t.grad is None or torch.isfinite(t.grad).all()
    assert sim.grad[0, 4].abs().max() == 0 and sim.grad[1, :, 3:].abs().max() == 0
    # changing padded logits changes nothing
    sim2 = sim.detach().clone()
    sim2[0, 4] = 1e4
    sim2[1, :, 3:] = -1e4
    la2 = sigmoid_log_double_softmax(sim2, z0.detach(), z1.detach(), MASK0, MASK1)
    res2 = loss({"log_assignment": la2, "sim": sim2}, MATCHES0, MASK0, MASK1)
    torch.testing.assert_close(res2["total"], res["total"].detach())


def test_no_matches_are_dustbin_negatives_and_empty_pairs_cost_nothing():
    # no ground-truth match, zero similarities and dustbin logits, M=2, N=3: the
    # row softmax gives each column 1/4 (3 columns + dustbin), the column softmax
    # 1/3 (2 rows + dustbin), so p_ij = 1/12, the row dustbin 1 - 3/12 = 3/4 and
    # the column dustbin 1 - 2/12 = 5/6; every node is an unmatched negative
    ones = (torch.ones(1, 2, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool))
    z = torch.tensor(0.0, dtype=torch.float64)
    sim = torch.zeros(1, 2, 3, dtype=torch.float64)
    la = dual_softmax_with_dustbin(sim, z, z, *ones)
    none = torch.full((1, 2), -1)
    res = AssignmentNLLLoss()({"log_assignment": la}, none, *ones)
    want = -(2 * math.log(3 / 4) + 3 * math.log(5 / 6)) / 5
    torch.testing.assert_close(
        res["nll_neg"], torch.tensor([want], dtype=torch.float64)
    )
    assert res["nll_pos"].item() == 0.0
    torch.testing.assert_close(res["total"], 0.5 * res["nll_neg"])
    res = InfoNCELoss()({"log_assignment": la, "sim": sim}, none, *ones)
    assert res["total"].item() == 0.0  # no anchor: nothing to classify
    # an empty graph 0: each column's only outlet is its dustbin (mass 1, -log 1
    # = 0), so both losses are exactly 0 and finite
    la = dual_softmax_with_dustbin(
        torch.zeros(1, 0, 3),
        torch.tensor(0.0),
        torch.tensor(0.0),
        torch.ones(1, 0, dtype=torch.bool),
        torch.ones(1, 3, dtype=torch.bool),
    )
    m0 = torch.empty(1, 0, dtype=torch.long)
    mask0, mask1 = (
        torch.ones(1, 0, dtype=torch.bool),
        torch.ones(1, 3, dtype=torch.bool),
    )
    for loss in (AssignmentNLLLoss(), InfoNCELoss()):
        res = loss(
            {"log_assignment": la, "sim": torch.zeros(1, 0, 3)}, m0, mask0, mask1
        )
        assert res["total"].shape == (1,) and res["total"].item() == 0.0


def test_deep_supervision_weights():
    out = random_output()
    la = out["log_assignment"].detach()
    good = perfect_output()["log_assignment"]
    layers = {"log_assignment": la, "log_assignment_layers": [good, la]}
    final = AssignmentNLLLoss(deep_supervision=False)(layers, MATCHES0, MASK0, MASK1)
    deep = AssignmentNLLLoss()(layers, MATCHES0, MASK0, MASK1)
    torch.testing.assert_close(deep["total"], final["total"] / 2, atol=1e-6, rtol=0)
    # token confidence: logits 0 give BCE log 2 on every real node, whatever
    # the target, so the mean over nodes and layers is log 2
    zeros = [
        (
            torch.zeros(MASK0.shape, dtype=la.dtype),
            torch.zeros(MASK1.shape, dtype=la.dtype),
        )
    ]
    conf = {**layers, "confidence_logits": zeros}
    with_conf = AssignmentNLLLoss()(conf, MATCHES0, MASK0, MASK1)
    torch.testing.assert_close(
        with_conf["confidence"], torch.full_like(deep["total"], math.log(2))
    )
    torch.testing.assert_close(with_conf["total"], deep["total"] + math.log(2))


def test_triplet_loss():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    loss = TripletLoss(margin=0.5)
    perfect = loss(a, a.clone())
    assert perfect["total"].abs().max() < 1e-5
    torch.testing.assert_close(perfect["d_an"], torch.full((3,), math.sqrt(2)))
    p = torch.tensor([[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]], requires_grad=True)
    res = loss(a, p)
    # sample 0: d_ap = sqrt 2, hardest negative p1 = a0 -> d_an = 0
    torch.testing.assert_close(res["total"][0], torch.tensor(math.sqrt(2) + 0.5))
    res["total"].sum().backward()
    assert torch.isfinite(p.grad).all()
    # same-label samples are not negatives; a lone sample has no negative -> 0
    lab = loss(a, p.detach(), labels=torch.tensor([0, 0, 1]))
    torch.testing.assert_close(lab["d_an"][0], (a[0] - p[2]).norm().detach())
    lone = loss(a[:1], p[:1].detach())
    assert lone["total"].item() == 0.0 and lone["has_negative"].item() == 0.0
    assert lone["d_an"].item() == 0.0
