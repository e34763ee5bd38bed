"""PairModel: the zero-shot prior it hands to LightGlue3D is VLM+Bert CosSim."""

from __future__ import annotations

import pytest
import torch

from sga.data.pair import GraphPair, collate
from sga.data.scene_graph import knn_edges
from sga.models import DGSAEncoder, LightGlue3D, PairModel
from sga.models.baselines import cosine_matrix, normalized_concat


def side(n: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n, 3, generator=g) * 3
    return {
        "pos": pos,
        "vl": torch.randn(n, 8, generator=g),
        "text": torch.randn(n, 4, generator=g),
        "size": torch.rand(n, 3, generator=g) + 0.1,
        "edge_index": knn_edges(pos, 3, None),
    }


def pair_batch() -> tuple:
    pairs, sides = [], []
    for i, (m, n) in enumerate([(3, 5), (2, 7)]):
        a, b = side(m, 2 * i), side(n, 2 * i + 1)
        sides.append((a, b))
        pairs.append(
            GraphPair(
                **{f"{k}0": v for k, v in a.items()},
                **{f"{k}1": v for k, v in b.items()},
                matches0=torch.full((m,), -1),
            )
        )
    return collate(pairs), sides


class Spy(LightGlue3D):
    """LightGlue3D that keeps the prior it was given."""

    def forward(self, *args, prior=None, **kwargs):  # noqa: ANN002, ANN003
        self.seen = prior
        return super().forward(*args, prior=prior, **kwargs)


@pytest.mark.parametrize(
    "use_vl,use_text", [(True, True), (False, True), (True, False)]
)
def test_prior_is_the_cosine_of_the_features_the_encoder_uses(use_vl, use_text):
    torch.manual_seed(0)
    enc = DGSAEncoder(
        vl_dim=8, text_dim=4, width=16, out_dim=16, heads=2, layers=1,
        use_vl=use_vl, use_text=use_text,
    )  # fmt: skip
    model = PairModel(enc, Spy(dim=16, layers=1, heads=2, zero_shot_prior=True))
    batch, sides = pair_batch()
    with torch.no_grad():
        out, dense = model.eval()(batch)
    for b, (a, c) in enumerate(sides):
        keys = [k for k, on in (("vl", use_vl), ("text", use_text)) if on]
        f0 = normalized_concat([a[k] for k in keys])[None]
        f1 = normalized_concat([c[k] for k in keys])[None]
        want = cosine_matrix(f0, f1)[0]
        m, n = want.shape
        torch.testing.assert_close(model.matcher.seen[b, :m, :n], want)
    assert out["log_assignment"].shape == (2, 4, 8)


def test_no_prior_without_the_option():
    enc = DGSAEncoder(vl_dim=8, text_dim=4, width=16, out_dim=16, heads=2, layers=1)
    model = PairModel(enc, Spy(dim=16, layers=1, heads=2)).eval()
    with torch.no_grad():
        model(pair_batch()[0])
    assert model.matcher.seen is None


def test_prior_needs_an_encoder_with_vl_or_text():
    enc = DGSAEncoder(
        vl_dim=8, text_dim=4, width=16, out_dim=16, heads=2, layers=1,
        use_vl=False, use_text=False,
    )  # fmt: skip
    with pytest.raises(ValueError, match="VL or text"):
        PairModel(enc, LightGlue3D(dim=16, layers=1, heads=2, zero_shot_prior=True))


def missing_model(matcher: type[LightGlue3D]) -> PairModel:
    """A tiny PairModel whose encoder reads absent features (learn_missing)."""
    torch.manual_seed(0)
    enc = DGSAEncoder(
        vl_dim=8, text_dim=4, width=16, out_dim=16, heads=2, layers=1,
        learn_missing=True,
    )  # fmt: skip
    return PairModel(enc, matcher(dim=16, layers=1, heads=2, zero_shot_prior=True))


def test_prior_with_every_feature_marked_present_is_the_plain_prior():
    model = missing_model(Spy)
    batch, _ = pair_batch()
    with torch.no_grad():
        plain, _ = model.eval()(batch)
        seen = model.matcher.seen.clone()
        for s in "01":
            batch[f"vl_mask{s}"] = torch.ones(batch[f"pos{s}"].shape[0], dtype=bool)
        masked, _ = model(batch)
    torch.testing.assert_close(model.matcher.seen, seen, atol=1e-6, rtol=0)
    torch.testing.assert_close(
        masked["log_assignment"], plain["log_assignment"], atol=1e-5, rtol=0
    )


def test_prior_uses_per_node_pair_only_the_modalities_both_carry():
    model = missing_model(Spy)
    batch, sides = pair_batch()
    # pair 0: node 1 of graph 0 has no VL; pair 1: graph 1 has no text at all
    vl0 = torch.ones(batch.pos0.shape[0], dtype=bool)
    vl0[1] = False
    text1 = torch.ones(batch.pos1.shape[0], dtype=bool)
    text1[batch.pos1_batch == 1] = False
    batch.vl_mask0, batch.text_mask1 = vl0, text1
    with torch.no_grad():
        model.eval()(batch)
    seen = model.matcher.seen
    (a0, c0), (a1, c1) = sides
    cos = {k: cosine_matrix(a0[k][None], c0[k][None])[0] for k in ("vl", "text")}
    want0 = (cos["vl"] + cos["text"]) / 2
    want0[1] = cos["text"][1]  # node 1: text only
    torch.testing.assert_close(seen[0, :3, :5], want0)
    want1 = cosine_matrix(a1["vl"][None], c1["vl"][None])[0]  # VL only
    torch.testing.assert_close(seen[1, :2, :7], want1)


def test_features_marked_absent_do_not_reach_the_scores():
    model = missing_model(LightGlue3D)
    batch, _ = pair_batch()
    for s in "01":
        batch[f"vl_mask{s}"] = torch.zeros(batch[f"pos{s}"].shape[0], dtype=bool)
    with torch.no_grad():
        a, _ = model.eval()(batch)
        batch.vl0 = torch.randn_like(batch.vl0) * 100
        b, _ = model(batch)
    torch.testing.assert_close(a["log_assignment"], b["log_assignment"])
    assert torch.isfinite(a["log_assignment"]).all()
