"""Assignment maths: similarities -> log-assignment `[B, M+1, N+1]` with dustbins.
B: pairs, M/N: nodes of graph 0/1 (padded).

The contract every matcher keeps (:mod:`sga.models.matchers`): the last row /
column is the dustbin; ``exp`` of an interior entry is a match score in [0, 1],
of a dustbin entry a "no match" score in [0, 1]; every real row of the
`M x (N+1)` part and every real column of the `(M+1) x N` part sums to *at most*
1; padded rows/columns and the corner are :data:`LOG_ZERO` (exp = 0).

- :func:`assignment_with_dustbins` / :func:`dual_softmax_with_dustbin`: the
  cosine matcher's (L) product of two softmaxes whose dustbins take exactly the
  missing mass;
- :func:`sigmoid_log_double_softmax`: LightGlue's matchability dustbins (H);
- :func:`log_optimal_transport`: Sinkhorn with a dustbin (SuperGlue);
- large inference problems are assembled block-wise into one buffer.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

LOG_ZERO = -1e9  # "log 0" for padded entries: finite, exp() == 0


# inference on B*M*N >= this many entries assembles the assignment block-wise into
# one buffer (:func:`_assignment_blockwise`); smaller problems and training use
# the plain formulas (bit-identical to before)
BLOCKWISE_MIN_ENTRIES = 1 << 22


_BLOCK_ENTRIES = 1 << 21  # entries of one row block
# LightGlue3D's dustbins: LightGlue's matchability `log sig(-z)` (default) or the
# complement `log(1 - sum)` of sga's checkpoint formats <= 3
DUSTBINS = ("matchability", "complement")


def default_masks(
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
