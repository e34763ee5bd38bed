"""Zero-shot matching baselines (no training). B: pairs, M/N: nodes of graph 0/1,
D: feature dim, A: candidate associations per pair.

- ``vlm``, ``bert``, ``vlm_bert``: cosine similarity of VLM (GroundingDINO), text
  (SBERT) or both features; each query node takes its highest-cosine node of graph 1
  when that cosine exceeds a threshold (many-to-one allowed), paper Sec. 5.1.
  "Their concatenation" is the concatenation of the L2-normalised parts scaled by
  1/sqrt(2), whose cosine is exactly the mean of the two cosines (so both readings
  of the paper agree, and neither feature dominates by its dimension or norm).
- ``roman``: a ROMAN-style geometric-consistency baseline (ROMAN's CLIPPER is not
  installable, so the idea is implemented here): candidate associations (i, j) are
  the Top-K nodes of graph 1 per query node above a similarity threshold; two
  associations (i, j), (k, l) are consistent when i != k, j != l and
  |d0(i, k) - d1(j, l)| < eps; the consistency graph, weighted by a Gaussian of the
  distance error and by the associations' similarities, is relaxed to its leading
  eigenvector (CLIPPER's spectral relaxation of the densest clique, by power
  iteration) and rounded greedily to a one-to-one set of pairwise consistent
  associations in decreasing eigenvector order.

:func:`run_baseline` runs any of them on the output of
:func:`sga.data.pair.dense_batch`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F

BASELINES = ("vlm", "bert", "vlm_bert", "roman")
# the node features each baseline reads (ROMAN-style: its default feature, vl)
BASELINE_MODALITIES: dict[str, tuple[str, ...]] = {
    "vlm": ("vl",),
    "bert": ("text",),
    "vlm_bert": ("vl", "text"),
    "roman": ("vl",),
}
# untuned starting points (Optuna tunes them per method, paper Sec. 5.1); VLM cosines
# of real GroundingDINO features: same label 0.96 +- 0.03, different 0.82 +- 0.07
DEFAULT_PARAMS: dict[str, dict[str, float]] = {
    "vlm": {"threshold": 0.9},
    "bert": {"threshold": 0.7},
    "vlm_bert": {"threshold": 0.8},
    "roman": {"sim_threshold": 0.85, "eps": 0.5},
}


def default_threshold(name: str) -> float:
    """The untuned score threshold of baseline `name` (ROMAN: its similarity gate)."""
    params = DEFAULT_PARAMS[name]
    return params.get("threshold", params.get("sim_threshold", 0.0))


def normalized_concat(parts: Sequence[torch.Tensor]) -> torch.Tensor:
    """Concatenate L2-normalised features `[..., Dk]`, scaled to unit norm overall.

    The cosine of two such concatenations is the mean of the parts' cosines.
    """
    if not parts:
        raise ValueError("normalized_concat needs at least one part")
    scale = 1.0 / math.sqrt(len(parts))
    return torch.cat([F.normalize(p.float(), dim=-1) * scale for p in parts], dim=-1)


def cosine_matrix(feat0: torch.Tensor, feat1: torch.Tensor) -> torch.Tensor:
    """Cosines `[B, M, N]` of `[B, M, D]` and `[B, N, D]` (0 for all-zero rows)."""
    a = F.normalize(feat0.float(), dim=-1)
    b = F.normalize(feat1.float(), dim=-1)
    return a @ b.transpose(1, 2)


def _masked(
    s: torch.Tensor, mask0: torch.Tensor | None, mask1: torch.Tensor | None
) -> torch.Tensor:
    """`s` `[B, M, N]` with -inf on padded rows and columns."""
    valid = torch.ones_like(s, dtype=torch.bool)
    if mask0 is not None:
        valid = valid & mask0.bool()[:, :, None]
    if mask1 is not None:
        valid = valid & mask1.bool()[:, None, :]
    return s.masked_fill(~valid, float("-inf"))


@torch.no_grad()
def cosine_baseline(
    feat0: torch.Tensor,
    feat1: torch.Tensor,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    threshold: float = 0.9,
) -> torch.Tensor:
    """Each query node takes its highest-cosine node when the cosine is > threshold.

    Args:
        feat0: features of graph 0 `[B, M, D]`.
        feat1: features of graph 1 `[B, N, D]`.
        mask0: `[B, M]` bool, True = real node; None = all real.
        mask1: `[B, N]` bool, True = real node; None = all real.
        threshold: minimal cosine (strictly exceeded).

    Returns:
        matches0 `[B, M]` long (-1 = none, many-to-one allowed; ties -> lower index).
    """
    b, m = feat0.shape[:2]
    out = torch.full((b, m), -1, dtype=torch.long, device=feat0.device)
    if m == 0 or feat1.shape[1] == 0:
        return out
    s = _masked(cosine_matrix(feat0, feat1), mask0, mask1)
    best = s.argmax(dim=2)
    score = s.gather(2, best[:, :, None])[:, :, 0]
    keep = (score > threshold) & torch.isfinite(score)
    return torch.where(keep, best, out)


def _pdist(pos: torch.Tensor) -> torch.Tensor:
    """Pairwise distances `[B, N, N]` of `[B, N, 3]`."""
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    return diff.pow(2).sum(-1).sqrt()


def _size_similarity(size0: torch.Tensor, size1: torch.Tensor) -> torch.Tensor:
    """Shape similarity `[B, M, N]`: geometric mean of sorted-extent ratios."""
    a = size0.float().abs().sort(dim=-1).values.clamp(min=1e-6)[:, :, None, :]
    c = size1.float().abs().sort(dim=-1).values.clamp(min=1e-6)[:, None, :, :]
    return (torch.minimum(a, c) / torch.maximum(a, c)).log().mean(-1).exp()


@torch.no_grad()
def roman_baseline(
    feat0: torch.Tensor,
    feat1: torch.Tensor,
    pos0: torch.Tensor,
    pos1: torch.Tensor,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    sim_threshold: float = 0.85,
    k: int = 5,
    eps: float = 0.5,
    sigma: float | None = None,
    n_iter: int = 50,
    size0: torch.Tensor | None = None,
    size1: torch.Tensor | None = None,
    size_weight: float = 0.0,
) -> torch.Tensor:
    """ROMAN-style matching: the largest weighted geometrically consistent set.

    Args:
        feat0: features of graph 0 `[B, M, D]` (VLM features in the paper).
        feat1: features of graph 1 `[B, N, D]`.
        pos0: positions of graph 0 `[B, M, 3]`.
        pos1: positions of graph 1 `[B, N, 3]`.
        mask0: `[B, M]` bool, True = real node; None = all real.
        mask1: `[B, N]` bool, True = real node; None = all real.
        sim_threshold: minimal similarity of a candidate association (strict).
        k: candidate associations per query node (Top-K by similarity).
        eps: consistency bound on the pairwise distance error (units of `pos`).
        sigma: width of the Gaussian consistency weight; None = eps.
        n_iter: power iterations for the leading eigenvector.
        size0: box sizes `[B, M, 3]` for the shape similarity (optional).
        size1: box sizes `[B, N, 3]`.
        size_weight: exponent of the shape similarity multiplied into the
            feature similarity (0 = features only).

    Returns:
        matches0 `[B, M]` long: one-to-one, -1 = none.
    """
    b, m = feat0.shape[:2]
    n = feat1.shape[1]
    out = torch.full((b, m), -1, dtype=torch.long, device=feat0.device)
    if m == 0 or n == 0 or k <= 0:
        return out
    s = cosine_matrix(feat0, feat1)
    if size_weight and size0 is not None and size1 is not None:
        s = s * _size_similarity(size0, size1).pow(size_weight)
    s = _masked(s, mask0, mask1)
    kk = min(k, n)
    sim, aj = s.topk(kk, dim=2)  # [B, M, K]
    ai = torch.arange(m, device=s.device)[None, :, None].expand(b, m, kk)
    sim, aj, ai = sim.reshape(b, -1), aj.reshape(b, -1), ai.reshape(b, -1)  # [B, A]
    ok = (sim > sim_threshold) & torch.isfinite(sim)
    sim = torch.where(ok, sim, torch.zeros_like(sim))
    # pairwise consistency of associations a = (i, j), c = (k, l)
    d0 = _pdist(pos0.float())
    d1 = _pdist(pos1.float())
    d0a = d0.gather(1, ai[:, :, None].expand(b, -1, m)).gather(
        2, ai[:, None, :].expand(b, ai.shape[1], -1)
    )
    d1a = d1.gather(1, aj[:, :, None].expand(b, -1, n)).gather(
        2, aj[:, None, :].expand(b, aj.shape[1], -1)
    )
    err = (d0a - d1a).abs()  # [B, A, A]
    cons = (
        (err < eps)
        & (ai[:, :, None] != ai[:, None, :])
        & (aj[:, :, None] != aj[:, None, :])
    )
    cons &= ok[:, :, None] & ok[:, None, :]
    sig = eps if sigma is None else sigma
    weight = (
        torch.exp(-0.5 * (err / sig) ** 2) * (sim[:, :, None] * sim[:, None, :]).sqrt()
    )
    w = torch.where(cons, weight, torch.zeros_like(weight))
    w = w + torch.diag_embed(sim)  # similarity prior on the diagonal
    # leading eigenvector of the non-negative affinity (power iteration)
    u = ok.float()
    for _ in range(n_iter):
        u = torch.bmm(w, u[:, :, None])[:, :, 0]
        u = u / u.norm(dim=1, keepdim=True).clamp(min=1e-12)
    # greedy rounding: decreasing u, keep what is consistent with all kept so far
    # (cons excludes shared i or j, so the set is one-to-one)
    feasible = ok & (u > 0)
    rows = torch.arange(b, device=s.device)
    for _ in range(ai.shape[1]):
        if not feasible.any():
            break
        best = torch.where(feasible, u, torch.full_like(u, -1.0)).argmax(dim=1)  # [B]
        take = feasible[rows, best]
        out[rows[take], ai[rows, best][take]] = aj[rows, best][take]
        feasible = feasible & cons[rows, best] & take[:, None]
    return out


def run_baseline(
    name: str, batch_dense: dict[str, torch.Tensor], **params
) -> torch.Tensor:
    """Run a zero-shot baseline on a padded batch.

    Args:
        name: one of ``"vlm"``, ``"bert"``, ``"vlm_bert"``, ``"roman"``.
        batch_dense: output of :func:`sga.data.pair.dense_batch` (``vl0``, ``text0``,
            ``pos0``, ``size0``, ``mask0`` and the same with suffix 1).
        params: keyword arguments of the baseline; missing ones come from
            ``DEFAULT_PARAMS``. For ``roman``, ``threshold`` is accepted as an
            alias of ``sim_threshold``; it also takes ``feature`` (``"vl"``,
            ``"text"`` or ``"vl_text"``, default ``"vl"``) and uses ``size0/1``
            when ``size_weight`` is set.

    Returns:
        matches0 `[B, M]` long, -1 = none.
    """
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {BASELINES}")
    d = batch_dense
    if name == "roman" and "threshold" in params:  # one name for every baseline
        params = {**params, "sim_threshold": params["threshold"]}
        del params["threshold"]
    kw = {**DEFAULT_PARAMS[name], **params}

    def need(key: str) -> torch.Tensor:
        if key not in d:
            raise KeyError(f"baseline {name!r} needs {key!r} in batch_dense")
        return d[key]

    def feats(kind: str, side: int) -> torch.Tensor:
        if kind == "vl":
            return need(f"vl{side}")
        if kind == "text":
            return need(f"text{side}")
        if kind == "vl_text":
            return normalized_concat([need(f"vl{side}"), need(f"text{side}")])
        raise ValueError(f"unknown feature {kind!r}; choose vl, text or vl_text")

    m0, m1 = d.get("mask0"), d.get("mask1")
    if name == "roman":
        kind = kw.pop("feature", "vl")
        if kw.get("size_weight"):
            kw.setdefault("size0", need("size0"))
            kw.setdefault("size1", need("size1"))
        return roman_baseline(
            feats(kind, 0), feats(kind, 1), need("pos0"), need("pos1"), m0, m1, **kw
        )
    kind = {"vlm": "vl", "bert": "text", "vlm_bert": "vl_text"}[name]
    return cosine_baseline(feats(kind, 0), feats(kind, 1), m0, m1, **kw)
