"""Zero-shot baselines: cosine variants, ROMAN-style consistency, run_baseline."""

from __future__ import annotations

import math

import pytest
import torch

from sga.metrics import matching_metrics_per_sample
from sga.models.baselines import (
    cosine_baseline,
    cosine_matrix,
    normalized_concat,
    roman_baseline,
    run_baseline,
)


def _rot_z(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ambiguous_chairs() -> dict[str, torch.Tensor]:
    """Two query chairs + a table; the map has 4 identical chairs, 2 of them decoys.

    Map: decoy chairs at (5,5), (6,5), true chairs at (0,0), (1,0), table (0,1).
    The query is the true trio rotated by 90 degrees and shifted.
    """
    g = torch.Generator().manual_seed(0)
    chair, table = torch.randn(2, 16, generator=g)
    pos1 = torch.tensor([[5.0, 5, 0], [6, 5, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0]])
    feat1 = torch.stack([chair, chair, chair, chair, table])
    pos0 = pos1[2:] @ _rot_z(90).T + torch.tensor([3.0, -2.0, 0.5])
    feat0 = torch.stack([chair, chair, table])
    gt0 = torch.tensor([[2, 3, 4]])
    return dict(
        vl0=feat0[None], vl1=feat1[None], pos0=pos0[None], pos1=pos1[None], gt0=gt0
    )


def test_cosine_baseline_hand_made_and_many_to_one() -> None:
    feat1 = torch.tensor([[[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]])
    feat0 = torch.tensor([[[2.0, 0.1, 0], [1, 1, 0], [0, 0, -1], [0.9, 0, 0.1]]])
    out = cosine_baseline(feat0, feat1, threshold=0.7)
    # row 1: cos .707 to both 0 and 1 (tie -> lower index); row 2: all <= 0
    assert out.tolist() == [[0, 0, -1, 0]]
    assert cosine_baseline(feat0, feat1, threshold=0.71).tolist() == [[0, -1, -1, 0]]
    mask1 = torch.tensor([[False, True, True]])
    assert cosine_baseline(feat0, feat1, None, mask1, threshold=0.0).tolist() == [
        [1, 1, -1, 2]
    ]
    mask0 = torch.tensor([[True, True, False, False]])
    assert cosine_baseline(feat0, feat1, mask0, None, 0.5).tolist() == [[0, 0, -1, -1]]


def test_normalized_concat_cosine_is_mean_of_cosines() -> None:
    g = torch.Generator().manual_seed(1)
    a0, a1 = torch.randn(2, 4, 8, generator=g), torch.randn(2, 5, 8, generator=g) * 3
    b0, b1 = torch.randn(2, 4, 3, generator=g) * 7, torch.randn(2, 5, 3, generator=g)
    both = cosine_matrix(normalized_concat([a0, b0]), normalized_concat([a1, b1]))
    mean = 0.5 * (cosine_matrix(a0, a1) + cosine_matrix(b0, b1))
    torch.testing.assert_close(both, mean)


def test_roman_picks_the_consistent_set_where_cosine_fails() -> None:
    d = _ambiguous_chairs()
    cos = cosine_baseline(d["vl0"], d["vl1"], threshold=0.5)
    assert cos.tolist() == [[0, 0, 4]]  # both chairs on the first decoy
    rom = roman_baseline(
        d["vl0"], d["vl1"], d["pos0"], d["pos1"], sim_threshold=0.5, eps=0.2
    )
    assert rom.tolist() == d["gt0"].tolist()
    f1_cos = matching_metrics_per_sample(cos, d["gt0"])["f1"]
    f1_rom = matching_metrics_per_sample(rom, d["gt0"])["f1"]
    assert f1_rom.item() == 1.0 and f1_cos.item() < 0.6


def test_roman_is_one_to_one_and_drops_inconsistent_outliers() -> None:
    d = _ambiguous_chairs()
    pos0 = d["pos0"].clone()
    pos0[0, 2] += torch.tensor([4.0, 0.0, 0.0])  # the table moves away: inconsistent
    rom = roman_baseline(
        d["vl0"], d["vl1"], pos0, d["pos1"], sim_threshold=0.5, eps=0.2
    )
    hit = rom[rom >= 0]
    assert hit.unique().numel() == hit.numel()
    assert rom[0, 2].item() == -1  # the moved table is not in the consistent set
    assert (rom[0, :2] >= 0).all()  # a consistent chair pair is kept


def test_roman_masks_equal_cropped_problems_and_random_invariants() -> None:
    g = torch.Generator().manual_seed(2)
    b, m, n = 4, 6, 9
    feat0, feat1 = torch.randn(b, m, 8, generator=g), torch.randn(b, n, 8, generator=g)
    feat0[:, :4] = feat1[:, :4] + 0.1 * torch.randn(b, 4, 8, generator=g)
    pos1 = torch.rand(b, n, 3, generator=g) * 4
    pos0 = torch.rand(b, m, 3, generator=g) * 4
    pos0[:, :4] = pos1[:, :4] @ _rot_z(30).T
    mask0 = torch.ones(b, m, dtype=torch.bool)
    mask1 = torch.ones(b, n, dtype=torch.bool)
    mask0[0, 5:], mask1[0, 7:] = False, False
    kw = dict(sim_threshold=0.3, eps=0.3)
    out = roman_baseline(feat0, feat1, pos0, pos1, mask0, mask1, **kw)
    crop = roman_baseline(
        feat0[:1, :5], feat1[:1, :7], pos0[:1, :5], pos1[:1, :7], **kw
    )
    assert out[0, :5].tolist() == crop[0].tolist() and out[0, 5].item() == -1
    for s in range(b):
        hit = out[s][out[s] >= 0]
        assert hit.unique().numel() == hit.numel()
        assert (out[s, :4] == torch.arange(4)).sum() >= 3  # the planted rigid set
    # a rigid motion of graph 0 changes nothing
    moved = roman_baseline(
        feat0, feat1, pos0 @ _rot_z(77).T + 2.0, pos1, mask0, mask1, **kw
    )
    assert torch.equal(out, moved)


def test_run_baseline_dispatch() -> None:
    d = _ambiguous_chairs()
    dense = {
        "vl0": d["vl0"],
        "vl1": d["vl1"],
        "text0": d["vl0"][..., :4],
        "text1": d["vl1"][..., :4],
        "pos0": d["pos0"],
        "pos1": d["pos1"],
        "mask0": torch.ones(1, 3, dtype=torch.bool),
        "mask1": torch.ones(1, 5, dtype=torch.bool),
    }
    assert torch.equal(
        run_baseline("vlm", dense, threshold=0.5),
        cosine_baseline(d["vl0"], d["vl1"], threshold=0.5),
    )
    assert run_baseline("roman", dense, sim_threshold=0.5, eps=0.2).tolist() == [
        [2, 3, 4]
    ]
    for name in ("bert", "vlm_bert"):
        out = run_baseline(name, dense, threshold=0.5)
        assert out.shape == (1, 3) and out.dtype == torch.long
    with pytest.raises(ValueError):
        run_baseline("sgreg", dense)
    with pytest.raises(KeyError):
        run_baseline("bert", {"vl0": d["vl0"], "vl1": d["vl1"]})


def test_empty_graphs() -> None:
    f0, f1 = torch.zeros(2, 0, 4), torch.randn(2, 3, 4)
    assert cosine_baseline(f0, f1).shape == (2, 0)
    assert roman_baseline(f0, f1, torch.zeros(2, 0, 3), torch.zeros(2, 3, 3)).shape == (
        2,
        0,
    )
    out = roman_baseline(
        f1, torch.zeros(2, 0, 4), torch.zeros(2, 3, 3), torch.zeros(2, 0, 3)
    )
    assert out.tolist() == [[-1] * 3] * 2


def test_roman_beats_cosine_on_real_confusable_instances(real_topology_map) -> None:
    """Real ScanNet-SG graph: query nodes wear the VLM feature of another instance of
    their label (same-label instances look alike); only geometry can tell them apart.
    """
    from sga.data.io import read_topology_map

    g = read_topology_map(real_topology_map)
    vl, pos = g.vl.float(), g.pos.float()
    by_name: dict[str, list[int]] = {}
    for i, name in enumerate(g.names):
        by_name.setdefault(name, []).append(i)
    gen = torch.Generator().manual_seed(0)
    f1 = {"cos": [], "roman": []}
    for _ in range(40):
        centre = pos[torch.randint(0, len(g.ids), (1,), generator=gen)]
        idx = (pos - centre).norm(dim=1).argsort()[:8]  # a frame: 8 nearby objects
        src = idx.clone()
        for q, i in enumerate(idx.tolist()):
            others = [o for o in by_name[g.names[i]] if o != i]
            if others:
                src[q] = others[int(torch.randint(0, len(others), (1,), generator=gen))]
        angle = float(torch.rand(1, generator=gen)) * 360.0
        pos0 = pos[idx] @ _rot_z(angle).T + 3.0
        feat0 = vl[src]
        cos = cosine_baseline(feat0[None], vl[None], threshold=0.9)
        rom = roman_baseline(
            feat0[None], vl[None], pos0[None], pos[None], sim_threshold=0.9, eps=0.2
        )
        f1["cos"].append(matching_metrics_per_sample(cos, idx[None])["f1"].item())
        f1["roman"].append(matching_metrics_per_sample(rom, idx[None])["f1"].item())
    mean = {k: sum(v) / len(v) for k, v in f1.items()}
    assert mean["roman"] >= 0.85  # measured 0.92
    assert mean["roman"] >= mean["cos"] + 0.15  # cosine measured 0.68
