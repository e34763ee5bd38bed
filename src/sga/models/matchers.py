"""Matchers: node descriptors of two graphs -> log-assignment with dustbins.
B: pairs, M/N: nodes of graph 0/1 (padded), D: width, L: layers.

Assignment contract (both matchers): ``log_assignment`` `[B, M+1, N+1]`, last row /
column = dustbin; ``exp`` of an interior entry is a match score in [0, 1], of a
dustbin entry a "no match" score in [0, 1]. For every real row i, ``exp`` of row i
of the `M x (N+1)` part sums to *at most* 1, and so does every real column j of the
`(M+1) x N` part. Entries of padded rows/columns and the corner are
:data:`LOG_ZERO` (exp = 0). Consumers (MNN, MCF, the rerank score, ``sga.align``'s
candidates) read the interior as scores and never renormalise rows.

- CosineMatcher (L): the interior is a product of two softmaxes that each see a
  dustbin logit, and the dustbins take exactly the missing mass
  (:func:`assignment_with_dustbins`): rows and columns sum to 1.
- LightGlue3D (H), ``dustbins="matchability"`` (default; LightGlue's
  :func:`sigmoid_log_double_softmax`): interior `log softmax_j + log softmax_i +
  log sig(z_i) + log sig(z_j)`, row dustbin `log sig(-z_i)`, column dustbin
  `log sig(-z_j)`. Row i sums to `sig(z_i) * sum_j(...) + sig(-z_i) <= 1`; the
  unmatched term trains `z` with its own gradient.
- LightGlue3D, ``dustbins="complement"`` (sga before checkpoint format 4): same
  interior, dustbins `log(1 - sum)` so that sums are exactly 1.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sga.nn.attention import CrossBlock, Linear, SelfBlock, Tokens, key_mask
from sga.nn.positional import LearnableFourierPositionalEncoding

LOG_ZERO = -1e9  # "log 0" for padded entries: finite, exp() == 0
MAX_PRIOR_SCALE = 100.0  # cap of LightGlue3D's learned zero-shot prior scale
# inference on B*M*N >= this many entries assembles the assignment block-wise into
# one buffer (:func:`_assignment_blockwise`); smaller problems and training use
# the plain formulas (bit-identical to before)
BLOCKWISE_MIN_ENTRIES = 1 << 22
_BLOCK_ENTRIES = 1 << 21  # entries of one row block
# LightGlue3D's dustbins: LightGlue's matchability `log sig(-z)` (default) or the
# complement `log(1 - sum)` of sga's checkpoint formats <= 3
DUSTBINS = ("matchability", "complement")


def _masks(
    x0: Tensor, x1: Tensor, mask0: Tensor | None, mask1: Tensor | None
) -> tuple[Tensor, Tensor]:
    """Default all-true masks `[B, M]`, `[B, N]`."""
    if mask0 is None:
        mask0 = torch.ones(x0.shape[:2], dtype=torch.bool, device=x0.device)
    if mask1 is None:
        mask1 = torch.ones(x1.shape[:2], dtype=torch.bool, device=x1.device)
    return mask0.bool(), mask1.bool()


def assignment_with_dustbins(interior: Tensor, mask0: Tensor, mask1: Tensor) -> Tensor:
    """Append complement dustbins to log-probabilities `[B, M, N]` -> `[B, M+1, N+1]`.

    `interior` must have row sums and column sums (after exp) at most 1. The row
    dustbin is `log(1 - sum_j p_ij)`, the column dustbin `log(1 - sum_i p_ij)`.
    """
    valid = mask0.unsqueeze(-1) & mask1.unsqueeze(-2)
    interior = interior.masked_fill(~valid, LOG_ZERO)
    p = interior.exp()
    one = 1.0 - torch.finfo(interior.dtype).eps
    dust0 = torch.log1p(-p.sum(2).clamp(min=0.0, max=one)).masked_fill(~mask0, LOG_ZERO)
    dust1 = torch.log1p(-p.sum(1).clamp(min=0.0, max=one)).masked_fill(~mask1, LOG_ZERO)
    return _append_dustbins(interior, dust0, dust1)


def _append_dustbins(interior: Tensor, dust0: Tensor, dust1: Tensor) -> Tensor:
    """`[B, M, N]` + row dustbins `[B, M]` + column dustbins `[B, N]` -> `[B, M+1, N+1]`
    (corner :data:`LOG_ZERO`)."""
    corner = interior.new_full((interior.shape[0], 1), LOG_ZERO)
    top = torch.cat([interior, dust0.unsqueeze(-1)], dim=2)  # [B, M, N+1]
    bottom = torch.cat([dust1, corner], dim=1).unsqueeze(1)  # [B, 1, N+1]
    return torch.cat([top, bottom], dim=1)


def _blockwise(sim: Tensor) -> bool:
    """Whether to assemble the assignment block-wise (large, no gradient)."""
    b, m, n = sim.shape
    no_grad = not (torch.is_grad_enabled() and sim.requires_grad)
    return no_grad and b * m * n >= BLOCKWISE_MIN_ENTRIES


def _assignment_blockwise(
    sim: Tensor,
    mask0: Tensor,
    mask1: Tensor,
    bin0: Tensor | None = None,
    bin1: Tensor | None = None,
    add0: Tensor | None = None,
    add1: Tensor | None = None,
) -> Tensor:
    """Inference form of both assignments, in one `[B, M+1, N+1]` buffer.

    Interior `(s - R_i) + (s - C_j) + add0_i + add1_j` with `R_i` the log-sum-exp
    of row i (and `bin0`), `C_j` that of column j (and `bin1`), then complement
    dustbins as :func:`assignment_with_dustbins`. Rows are processed in blocks, so
    besides `sim` and the result only a block of `[rows, N]` is ever allocated.
    Equal to the plain formulas up to float rounding (tested).
    """
    b, m, n = sim.shape
    rows = max(1, _BLOCK_ENTRIES // max(1, b * n))
    spans = [(a, min(m, a + rows)) for a in range(0, m, rows)]

    def block(a: int, e: int) -> tuple[Tensor, Tensor]:
        valid = mask0[:, a:e, None] & mask1[:, None, :]
        return sim[:, a:e].masked_fill(~valid, LOG_ZERO), valid

    row_lse = sim.new_empty(b, m)
    col_lse = sim.new_full((b, n), float("-inf"))
    for a, e in spans:
        s, _ = block(a, e)
        row_lse[:, a:e] = torch.logsumexp(s, 2)
        col_lse = torch.logaddexp(col_lse, torch.logsumexp(s, 1))
    if bin0 is not None:
        row_lse = torch.logaddexp(row_lse, bin0.expand(b).view(b, 1).to(sim.dtype))
    if bin1 is not None:
        col_lse = torch.logaddexp(col_lse, bin1.expand(b).view(b, 1).to(sim.dtype))
    out = sim.new_empty(b, m + 1, n + 1)
    row_sum, col_sum = sim.new_zeros(b, m), sim.new_zeros(b, n)
    for a, e in spans:
        s, valid = block(a, e)
        x = (s - row_lse[:, a:e, None]) + (s - col_lse[:, None, :])
        if add0 is not None:
            x += add0[:, a:e, None]
        if add1 is not None:
            x += add1[:, None, :]
        x.masked_fill_(~valid, LOG_ZERO)
        out[:, a:e, :n] = x
        p = x.exp_()
        row_sum[:, a:e] = p.sum(2)
        col_sum += p.sum(1)
    one = 1.0 - torch.finfo(sim.dtype).eps
    out[:, :m, n] = torch.log1p(-row_sum.clamp(min=0.0, max=one)).masked_fill(
        ~mask0, LOG_ZERO
    )
    out[:, m, :n] = torch.log1p(-col_sum.clamp(min=0.0, max=one)).masked_fill(
        ~mask1, LOG_ZERO
    )
    out[:, m, n] = LOG_ZERO
    return out


def sigmoid_log_double_softmax(
    sim: Tensor,
    z0: Tensor,
    z1: Tensor,
    mask0: Tensor,
    mask1: Tensor,
    dustbins: str = "matchability",
) -> Tensor:
    """LightGlue's assignment with masks.

    Interior `log softmax_j(s) + log softmax_i(s) + log sig(z0_i) + log sig(z1_j)`
    over the real entries of `sim` `[B, M, N]`; `z0 [B, M]`, `z1 [B, N]` are
    matchability logits. Dustbins (:data:`DUSTBINS`): "matchability" is
    LightGlue's `log sig(-z0_i)`, `log sig(-z1_j)`; "complement" is
    :func:`assignment_with_dustbins`. Returns `[B, M+1, N+1]` (module docstring
    contract).
    """
    if dustbins not in DUSTBINS:
        raise ValueError(f"dustbins must be one of {DUSTBINS}, got {dustbins!r}")
    if _blockwise(sim):
        la = _assignment_blockwise(
            sim, mask0, mask1, add0=F.logsigmoid(z0), add1=F.logsigmoid(z1)
        )
        if dustbins == "matchability":  # no grad here: overwrite in place
            m, n = sim.shape[1:]
            la[:, :m, n] = F.logsigmoid(-z0).masked_fill(~mask0, LOG_ZERO)
            la[:, m, :n] = F.logsigmoid(-z1).masked_fill(~mask1, LOG_ZERO)
        return la
    valid = mask0.unsqueeze(-1) & mask1.unsqueeze(-2)
    s = sim.masked_fill(~valid, LOG_ZERO)
    interior = (
        F.log_softmax(s, 2)
        + F.log_softmax(s, 1)
        + F.logsigmoid(z0).unsqueeze(-1)
        + F.logsigmoid(z1).unsqueeze(-2)
    )
    if dustbins == "complement":
        return assignment_with_dustbins(interior, mask0, mask1)
    return _append_dustbins(
        interior.masked_fill(~valid, LOG_ZERO),
        F.logsigmoid(-z0).masked_fill(~mask0, LOG_ZERO),
        F.logsigmoid(-z1).masked_fill(~mask1, LOG_ZERO),
    )


def dual_softmax_with_dustbin(
    sim: Tensor, bin0: Tensor, bin1: Tensor, mask0: Tensor, mask1: Tensor
) -> Tensor:
    """Dual softmax where each row (column) softmax also sees a dustbin logit.

    Interior `log softmax_j([s_i, bin0])_j + log softmax_i([s_j; bin1])_i` over real
    entries of `sim` `[B, M, N]`; `bin0`, `bin1` are scalars or `[B]`. Returns
    `[B, M+1, N+1]` (module docstring contract).
    """
    b, m, n = sim.shape
    if _blockwise(sim):
        return _assignment_blockwise(sim, mask0, mask1, bin0=bin0, bin1=bin1)
    valid = mask0.unsqueeze(-1) & mask1.unsqueeze(-2)
    s = sim.masked_fill(~valid, LOG_ZERO)
    col = bin0.expand(b).view(b, 1, 1).expand(b, m, 1).to(s.dtype)
    row = bin1.expand(b).view(b, 1, 1).expand(b, 1, n).to(s.dtype)
    lp0 = F.log_softmax(torch.cat([s, col], 2), 2)[:, :, :n]
    lp1 = F.log_softmax(torch.cat([s, row], 1), 1)[:, :m, :]
    return assignment_with_dustbins(lp0 + lp1, mask0, mask1)


def _matchability(log_assignment: Tensor) -> tuple[Tensor, Tensor]:
    """Probability that a node is matched: `1 - exp(dustbin)`, `[B, M]`, `[B, N]`."""
    return -torch.expm1(log_assignment[:, :-1, -1]), -torch.expm1(
        log_assignment[:, -1, :-1]
    )


def _output(la: Tensor, sim: Tensor, mask0: Tensor, mask1: Tensor) -> dict[str, Tensor]:
    """A matcher's output whose matchability is read off its dustbins."""
    p0, p1 = _matchability(la)
    return {
        "log_assignment": la,
        "sim": sim,
        "matchability0": p0 * mask0,
        "matchability1": p1 * mask1,
    }


def _check_width(desc0: Tensor, desc1: Tensor, dim: int) -> None:
    if desc0.shape[-1] != dim or desc1.shape[-1] != dim:
        raise ValueError(f"descriptors must have width {dim}")


class CosineMatcher(nn.Module):
    """Efficient matcher "L": scaled cosine similarity with learnable dustbins.

    `sim = exp(s) * cos(desc0_i, desc1_j)` with a learnable log-scale `s` (CLIP's
    temperature, initialised to `1 / temperature`, capped at `max_scale`); the
    dustbin logits are `exp(s) * b0`, `exp(s) * b1` with cosine-unit thresholds
    `b0`, `b1` (:func:`dual_softmax_with_dustbin`), learnable unless
    ``learn_dustbin=False``: InfoNCE alone (the paper's loss for L) gives them no
    gradient, so the L configs keep them fixed; the assignment NLL trains them.

    Args:
        dim: descriptor width D (only checked).
        temperature: initial temperature.
        learn_temperature: make the scale learnable.
        max_scale: upper bound of `exp(s)`.
        dustbin: initial (or fixed) dustbin threshold in cosine units.
        learn_dustbin: make the thresholds learnable parameters.
    """

    def __init__(
        self,
        dim: int = 512,
        temperature: float = 0.07,
        learn_temperature: bool = True,
        max_scale: float = 100.0,
        dustbin: float = 0.5,
        learn_dustbin: bool = True,
    ):
        super().__init__()
        self.dim, self.max_scale = dim, max_scale
        log_scale = torch.tensor(math.log(1.0 / temperature))
        if learn_temperature:
            self.log_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_scale", log_scale)
        bins = torch.full((2,), float(dustbin))
        self.learn_dustbin = learn_dustbin
        if learn_dustbin:
            self.dustbin = nn.Parameter(bins)
        else:
            self.register_buffer("dustbin", bins)

    @property
    def scale(self) -> Tensor:
        """Current similarity scale `exp(s)` (a 0-d tensor)."""
        return self.log_scale.exp().clamp(max=self.max_scale)

    def forward(
        self,
        desc0: Tensor,
        desc1: Tensor,
        pos0: Tensor | None = None,
        pos1: Tensor | None = None,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Match two padded descriptor sets.

        Args:
            desc0: `[B, M, D]`; desc1: `[B, N, D]`.
            pos0: `[B, M, 3]`, pos1: `[B, N, 3]`, unused (interface of matchers).
            mask0: `[B, M]` bool, True = real node (None = all real); mask1 `[B, N]`.

        Returns:
            ``log_assignment`` `[B, M+1, N+1]`, ``sim`` `[B, M, N]` (scaled cosine,
            padded entries 0), ``matchability0`` `[B, M]`, ``matchability1`` `[B, N]`.
        """
        _check_width(desc0, desc1, self.dim)
        mask0, mask1 = _masks(desc0, desc1, mask0, mask1)
        d0 = F.normalize(desc0.masked_fill(~mask0.unsqueeze(-1), 0.0), dim=-1)
        d1 = F.normalize(desc1.masked_fill(~mask1.unsqueeze(-1), 0.0), dim=-1)
        scale = self.scale
        sim = scale * torch.einsum("bmd,bnd->bmn", d0, d1)
        la = dual_softmax_with_dustbin(
            sim, scale * self.dustbin[0], scale * self.dustbin[1], mask0, mask1
        )
        return _output(la, sim, mask0, mask1)


def log_optimal_transport(
    scores: Tensor, alpha: Tensor, mask0: Tensor, mask1: Tensor, iters: int
) -> Tensor:
    """Entropic optimal transport with a dustbin row and column, in log space
    (SuperGlue's formulation, which SG-Reg's matching head uses).

    Per pair with m real rows and n real columns: the scores `[M, N]` get a
    dustbin row and column of the learned logit `alpha`; the marginals are 1 per
    real node and n (dustbin row) / m (dustbin column), all divided by m + n;
    `iters` Sinkhorn iterations (rows, then columns) scale the coupling, which
    is returned multiplied by m + n. Real columns and the dustbin column then sum
    to exactly 1 (m for the dustbin column), real rows to 1 up to the
    iterations' tolerance, so every entry is a score in [0, 1]. Padded rows,
    columns and the corner are :data:`LOG_ZERO`; a graph with no real node gives
    the other graph's nodes a dustbin score of 1.

    Args:
        scores: `[B, M, N]` similarity logits (float32 recommended).
        alpha: 0-d dustbin logit.
        mask0: `[B, M]` bool, True = real; mask1: `[B, N]`.
        iters: Sinkhorn iterations.

    Returns:
        `[B, M+1, N+1]` log-assignment (last row / column = dustbin).
    """
    b, m, n = scores.shape
    dt = scores.dtype
    rows = torch.cat([mask0, mask0.new_ones(b, 1)], 1)  # [B, M+1]
    cols = torch.cat([mask1, mask1.new_ones(b, 1)], 1)  # [B, N+1]
    valid = rows.unsqueeze(-1) & cols.unsqueeze(-2)
    z = alpha.to(dt).expand(b, m + 1, n + 1).clone()
    z[:, :m, :n] = scores
    z = z.masked_fill(~valid, LOG_ZERO)
    ms, ns = mask0.sum(1).to(dt), mask1.sum(1).to(dt)
    norm = -(ms + ns).clamp(min=1.0).log()  # [B]

    def marginal(mask: Tensor, other: Tensor) -> Tensor:
        real = norm.unsqueeze(1).expand(b, mask.shape[1])
        real = real.masked_fill(~mask, LOG_ZERO)
        binv = torch.where(other > 0, other.clamp(min=1.0).log() + norm, LOG_ZERO)
        return torch.cat([real, binv.unsqueeze(1)], 1)

    log_mu, log_nu = marginal(mask0, ns), marginal(mask1, ms)
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(z + v.unsqueeze(1), dim=2)
        v = log_nu - torch.logsumexp(z + u.unsqueeze(2), dim=1)
    out = z + u.unsqueeze(2) + v.unsqueeze(1) - norm.view(b, 1, 1)
    out = out.masked_fill(~valid, LOG_ZERO)
    out[:, m, n] = LOG_ZERO  # the corner: no pair is "dustbin to dustbin"
    return out


class OptimalTransportMatcher(nn.Module):
    """SG-Reg-style matching head: projected descriptors, dot-product scores
    `<W d0_i, W d1_j> / sqrt(D)` and a learnable-dustbin optimal transport
    (:func:`log_optimal_transport`, SuperGlue's Sinkhorn, as SG-Reg matches its
    scene-graph nodes). With :class:`~sga.models.TGNNEncoder` reading text and
    box size only (no VL), it is the SG-Reg-style learned baseline
    (`configs/f2s/sgreg.yaml`); SG-Reg's point-cloud shape branch is left out:
    ScanNet-SG pairs carry no per-object points.

    Args:
        dim: descriptor width D.
        iters: Sinkhorn iterations (SuperGlue's 100).
        bin_init: initial dustbin logit.
    """

    def __init__(self, dim: int = 512, iters: int = 100, bin_init: float = 1.0):
        super().__init__()
        if iters < 1:
            raise ValueError("iters must be >= 1")
        self.dim, self.iters = dim, iters
        self.final_proj = nn.Linear(dim, dim)
        self.bin_score = nn.Parameter(torch.tensor(float(bin_init)))

    def forward(
        self,
        desc0: Tensor,
        desc1: Tensor,
        pos0: Tensor | None = None,
        pos1: Tensor | None = None,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Match two padded descriptor sets (same interface as
        :class:`CosineMatcher`; positions are unused: the encoder carries the
        geometry).

        Returns:
            ``log_assignment`` `[B, M+1, N+1]`, ``sim`` `[B, M, N]` (scores,
            padded entries 0), ``matchability0`` `[B, M]`, ``matchability1``
            `[B, N]`.
        """
        _check_width(desc0, desc1, self.dim)
        mask0, mask1 = _masks(desc0, desc1, mask0, mask1)
        m0 = self.final_proj(desc0.float().masked_fill(~mask0.unsqueeze(-1), 0.0))
        m1 = self.final_proj(desc1.float().masked_fill(~mask1.unsqueeze(-1), 0.0))
        sim = torch.einsum("bmd,bnd->bmn", m0, m1) / self.dim**0.5
        sim = sim.masked_fill(~(mask0.unsqueeze(-1) & mask1.unsqueeze(-2)), 0.0)
        la = log_optimal_transport(sim, self.bin_score, mask0, mask1, self.iters)
        return _output(la, sim, mask0, mask1)


def normalize_positions(
    pos0: Tensor, pos1: Tensor, mask0: Tensor, mask1: Tensor
) -> tuple[Tensor, Tensor]:
    """Centre each graph on its masked mean; divide both by one scale per pair.

    The scale is the largest distance of a real node to its graph's centre over
    both graphs, so the metric ratio between the graphs is kept. Padded rows -> 0.
    """

    def centre(p: Tensor, m: Tensor) -> tuple[Tensor, Tensor]:
        w = m.unsqueeze(-1).to(p.dtype)
        c = (p * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp(min=1.0)
        q = (p - c) * w
        return q, q.norm(dim=-1).amax(-1) if q.shape[1] else q.new_zeros(q.shape[0])

    q0, r0 = centre(pos0.masked_fill(~mask0.unsqueeze(-1), 0.0), mask0)
    q1, r1 = centre(pos1.masked_fill(~mask1.unsqueeze(-1), 0.0), mask1)
    scale = torch.maximum(r0, r1)
    scale = torch.where(scale > 1e-6, scale, torch.ones_like(scale)).view(-1, 1, 1)
    return q0 / scale, q1 / scale


class MatchAssignment(nn.Module):
    """LightGlue's per-layer head: similarity + matchability logits."""

    def __init__(self, dim: int, dustbins: str = "matchability"):
        super().__init__()
        if dustbins not in DUSTBINS:
            raise ValueError(f"dustbins must be one of {DUSTBINS}, got {dustbins!r}")
        self.dustbins = dustbins
        self.final_proj = Linear(dim, dim)
        self.matchability = nn.Linear(dim, 1)

    def forward(
        self,
        desc0: Tensor,
        desc1: Tensor,
        mask0: Tensor,
        mask1: Tensor,
        bias: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """`(log_assignment [B, M+1, N+1], sim [B, M, N], z0 [B, M], z1 [B, N])`;
        `bias` `[B, M, N]` (float32) is added to the similarity."""
        d = desc0.shape[-1]
        m0 = self.final_proj(desc0) / d**0.25
        m1 = self.final_proj(desc1) / d**0.25
        sim = torch.einsum("bmd,bnd->bmn", m0, m1)
        z0 = self.matchability(desc0).squeeze(-1)
        z1 = self.matchability(desc1).squeeze(-1)
        acc = torch.promote_types(sim.dtype, torch.float32)  # bf16 layers: fp32 here
        sim, z0, z1 = sim.to(acc), z0.to(acc), z1.to(acc)
        if bias is not None:
            sim = sim + bias
        la = sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1, self.dustbins)
        return la, sim, z0, z1


class TokenConfidence(nn.Module):
    """LightGlue's token confidence head (on detached descriptors)."""

    def __init__(self, dim: int):
        super().__init__()
        self.token = nn.Linear(dim, 1)

    def forward(self, desc0: Tensor, desc1: Tensor) -> tuple[Tensor, Tensor]:
        """Confidence logits `[B, M]`, `[B, N]`."""
        return (
            self.token(desc0.detach()).squeeze(-1),
            self.token(desc1.detach()).squeeze(-1),
        )


class LightGlue3D(nn.Module):
    """LightGlue lifted to 3D (matcher "H").

    Positions are normalised per pair (:func:`normalize_positions`) and enter the
    self-attention through a learnable Fourier rotary encoding over 3D; each of
    the `layers` layers is a self block then a cross block. Every layer has a
    :class:`MatchAssignment` head; heads of earlier layers are evaluated for deep
    supervision (training, or ``return_layers=True``). With ``adaptive_depth``,
    inference stops after a layer once the fraction of confident real tokens
    (over the whole batch: all pairs stop together) exceeds ``depth_confidence``
    (LightGlue's rule; the token heads are trained by ``confidence_loss``); when
    off it changes nothing.

    The layers run in the dtype of the parameters: ``matcher.to(torch.bfloat16)``
    gives bf16 inference (descriptors are cast on entry; positions are normalised
    in their own dtype; the assignment, ``sim`` and matchability are computed and
    returned in float32). On CPUs with AMX / AVX512-BF16 that is about 1.7x
    faster at batch 1 and 3x at batch 64 (``bench/bench_models.py``).

    With ``zero_shot_prior`` (an addition to the paper's matcher), every
    assignment head adds ``exp(s) * prior`` to its similarity, where ``prior`` is
    the zero-shot VLM+Bert cosine of the raw node features (computed by
    :class:`~sga.models.PairModel`) and ``s`` a learnable log-scale: the
    transformer then learns a correction to the cosine instead of rebuilding it
    from projected features, which blur the fine, instance-level detail of the
    VL features that the cosine uses directly.

    Args:
        dim: width D.
        layers: transformer layers L.
        heads: attention heads.
        input_dim: descriptor width if different from `dim` (adds a projection).
        adaptive_depth: enable early stopping at inference.
        depth_confidence: fraction of confident tokens to stop.
        pos_gamma: initial frequency spread of the positional encoding.
        zero_shot_prior: add the scaled zero-shot cosine prior to the similarity.
        prior_init: initial scale `exp(s)` of the prior (the scale is capped at
            `MAX_PRIOR_SCALE`; under bf16 `s` is stored in bf16 too, which moves
            the scale by under 1 %).
        dustbins: "matchability" (LightGlue's `log sig(-z)`, the paper's) or
            "complement" (`log(1 - sum)`, what checkpoints of format <= 3 were
            trained with); see the module docstring.
    """

    def __init__(
        self,
        dim: int = 512,
        layers: int = 9,
        heads: int = 4,
        input_dim: int | None = None,
        adaptive_depth: bool = False,
        depth_confidence: float = 0.95,
        pos_gamma: float = 1.0,
        zero_shot_prior: bool = False,
        prior_init: float = 30.0,
        dustbins: str = "matchability",
    ):
        super().__init__()
        if not 0 < prior_init <= MAX_PRIOR_SCALE:
            raise ValueError(f"prior_init must be in (0, {MAX_PRIOR_SCALE}]")
        if dim % heads or (dim // heads) % 2:
            raise ValueError(f"dim / heads must be an even integer ({dim}/{heads})")
        self.dim, self.n_layers, self.heads = dim, layers, heads
        self.adaptive_depth, self.depth_confidence = adaptive_depth, depth_confidence
        in_dim = input_dim or dim
        self.input_proj = Linear(in_dim, dim) if in_dim != dim else nn.Identity()
        self.posenc = LearnableFourierPositionalEncoding(3, dim // heads, pos_gamma)
        self.self_blocks = nn.ModuleList(SelfBlock(dim, heads) for _ in range(layers))
        self.cross_blocks = nn.ModuleList(CrossBlock(dim, heads) for _ in range(layers))
        self.dustbins = dustbins
        self.log_assignment = nn.ModuleList(
            MatchAssignment(dim, dustbins) for _ in range(layers)
        )
        self.token_confidence = nn.ModuleList(
            TokenConfidence(dim) for _ in range(layers - 1)
        )
        self.zero_shot_prior = zero_shot_prior
        self.prior_log_scale = (
            nn.Parameter(torch.tensor(math.log(prior_init)))
            if zero_shot_prior
            else None
        )

    def confidence_threshold(self, layer: int) -> float:
        """LightGlue's per-layer token confidence threshold."""
        return min(max(0.8 + 0.1 * math.exp(-4.0 * layer / self.n_layers), 0.0), 1.0)

    def forward(
        self,
        desc0: Tensor,
        desc1: Tensor,
        pos0: Tensor,
        pos1: Tensor,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
        return_layers: bool | None = None,
        prior: Tensor | None = None,
    ) -> dict:
        """Match two padded graphs.

        Args:
            desc0: `[B, M, Din]`; desc1: `[B, N, Din]`.
            pos0: `[B, M, 3]`; pos1: `[B, N, 3]`.
            mask0: `[B, M]` bool (None = all real); mask1: `[B, N]`.
            return_layers: compute every layer's assignment (default: training).
            prior: `[B, M, N]` zero-shot cosine of the raw node features; needed
                exactly when ``zero_shot_prior`` is on.

        Returns:
            ``log_assignment`` `[B, M+1, N+1]`, ``sim`` `[B, M, N]` (the prior
            term included when on), ``matchability0`` `[B, M]`,
            ``matchability1`` `[B, N]` (sigmoid of the matchability logits, 0
            on padding), ``stop_layer`` (int, layers run),
            ``desc0``/``desc1`` (final descriptors); with layers also
            ``log_assignment_layers`` (list of L `[B, M+1, N+1]`, last = final) and
            in training ``confidence_loss`` `[B]` (token confidence BCE).
        """
        mask0, mask1 = _masks(desc0, desc1, mask0, mask1)
        if return_layers is None:
            return_layers = self.training
        bias = self._prior_bias(prior, mask0, mask1)
        dtype = self.log_assignment[0].matchability.weight.dtype
        # position-wise layers on the real tokens only, attention padded (Tokens)
        tokens = Tokens.of(mask0, mask1)
        m, n, full = tokens.m, tokens.n, tokens.full
        x = self.input_proj(tokens.pack(desc0.to(dtype), desc1.to(dtype)))
        p0, p1 = normalize_positions(pos0, pos1, mask0, mask1)
        enc = self.posenc(tokens.pack(p0, p1).to(x.dtype)[None])  # [2, 1, 1, T, Dh]
        enc = enc.view(2, -1, 1, enc.shape[-1])  # packed: [2, T, 1, Dh]
        am0, has0 = key_mask(None if full else mask0)
        am1, has1 = key_mask(None if full else mask1)
        num_real = int(mask0.sum() + mask1.sum())
        layers_la: list[Tensor] = []
        conf_logits: list[tuple[Tensor, Tensor]] = []
        stop = self.n_layers
        for i in range(self.n_layers):  # x0, x1: padded, made where a head reads them
            if m and n:
                x = self.self_blocks[i].packed(x, tokens, enc, am0, am1)
                x = self.cross_blocks[i].packed(x, tokens, am0, am1, has0, has1)
            elif m or n:  # one graph empty: self-attention only
                x = self.self_blocks[i].packed(x, tokens, enc, am0, am1)
            last = i == self.n_layers - 1
            if last or return_layers or (self.adaptive_depth and not self.training):
                x0, x1 = tokens.pad(x)
            if last:
                break
            if return_layers:
                layers_la.append(self.log_assignment[i](x0, x1, mask0, mask1, bias)[0])
                if self.training:
                    conf_logits.append(self.token_confidence[i](x0, x1))
            if self.adaptive_depth and not self.training and num_real:
                c0, c1 = self.token_confidence[i](x0, x1)
                conf = torch.cat([c0.sigmoid()[mask0], c1.sigmoid()[mask1]])
                ratio = (
                    1.0 - (conf < self.confidence_threshold(i)).float().sum() / num_real
                )
                if ratio > self.depth_confidence:
                    stop = i + 1
                    break
        la, sim, z0, z1 = self.log_assignment[stop - 1](x0, x1, mask0, mask1, bias)
        out: dict = {
            "log_assignment": la,
            "sim": sim.masked_fill(~(mask0.unsqueeze(-1) & mask1.unsqueeze(-2)), 0.0),
            "matchability0": torch.sigmoid(z0) * mask0,
            "matchability1": torch.sigmoid(z1) * mask1,
            "stop_layer": stop,
            "desc0": x0,
            "desc1": x1,
        }
        if return_layers:
            out["log_assignment_layers"] = layers_la + [la]
            if self.training:
                out["confidence_loss"] = self._confidence_loss(
                    conf_logits, layers_la, la, mask0, mask1
                )
        return out

    def _prior_bias(
        self, prior: Tensor | None, mask0: Tensor, mask1: Tensor
    ) -> Tensor | None:
        """`exp(s) * prior` `[B, M, N]` in float32 (None without the prior)."""
        if not self.zero_shot_prior:
            if prior is not None:
                raise ValueError("got a prior but zero_shot_prior is off")
            return None
        shape = (mask0.shape[0], mask0.shape[1], mask1.shape[1])
        if prior is None or tuple(prior.shape) != shape:
            got = None if prior is None else tuple(prior.shape)
            raise ValueError(
                f"LightGlue3D(zero_shot_prior=True) needs prior of shape {shape},"
                f" got {got}"
            )
        if not torch.isfinite(prior).all():
            raise ValueError("prior has non-finite values")
        scale = self.prior_log_scale.float().exp().clamp(max=MAX_PRIOR_SCALE)
        return scale * prior.float()

    @staticmethod
    def _confidence_loss(
        logits: list[tuple[Tensor, Tensor]],
        layers_la: list[Tensor],
        final: Tensor,
        mask0: Tensor,
        mask1: Tensor,
    ) -> Tensor:
        """BCE of each layer's token confidence vs "same argmax as the final layer"."""
        b = final.shape[0]
        total = final.new_zeros(b)
        if not logits:
            return total
        final = final.detach()
        f0, f1 = final[:, :-1, :].argmax(-1), final[:, :, :-1].argmax(-2)
        w0, w1 = mask0.to(final.dtype), mask1.to(final.dtype)
        cnt = (w0.sum(-1) + w1.sum(-1)).clamp(min=1.0)
        for (l0, l1), la in zip(logits, layers_la, strict=True):
            la = la.detach()
            t0 = (la[:, :-1, :].argmax(-1) == f0).to(final.dtype)
            t1 = (la[:, :, :-1].argmax(-2) == f1).to(final.dtype)
            bce0 = F.binary_cross_entropy_with_logits(l0, t0, reduction="none")
            bce1 = F.binary_cross_entropy_with_logits(l1, t1, reduction="none")
            total = total + ((bce0 * w0).sum(-1) + (bce1 * w1).sum(-1)) / cnt
        return total / len(logits)
