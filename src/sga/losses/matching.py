"""Node-matching losses. B: pairs, M/N: nodes of graph 0/1 (padded), L: layers."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sga.losses.confidence import token_confidence_loss
from sga.models.assignment import LOG_ZERO


def gt_assignment(
    matches0: Tensor, mask0: Tensor, mask1: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Ground truth as a dense positive matrix.

    Args:
        matches0: `[B, M]` long, index into graph 1 or -1 (no match / padding).
        mask0: `[B, M]` bool; mask1: `[B, N]` bool.

    Returns:
        `pos [B, M, N]` bool (several rows may share a column), `unmatched0 [B, M]`
        and `unmatched1 [B, N]` (real nodes with no ground-truth partner).
    """
    b, m = matches0.shape
    n = mask1.shape[1]
    mask0, mask1 = mask0.bool(), mask1.bool()
    ok = (matches0 >= 0) & mask0
    idx = matches0.clamp(min=0, max=max(n - 1, 0))
    if n:
        ok = ok & torch.gather(mask1, 1, idx)
    pos = torch.zeros(b, m, n, dtype=torch.bool, device=matches0.device)
    if n and m:
        pos.scatter_(2, idx.unsqueeze(-1), ok.unsqueeze(-1))
    unmatched0 = mask0 & ~pos.any(2)
    unmatched1 = mask1 & ~pos.any(1)
    return pos, unmatched0, unmatched1


def assignment_nll(
    log_assignment: Tensor,
    pos: Tensor,
    unmatched0: Tensor,
    unmatched1: Tensor,
    balancing: float = 0.5,
    share_columns: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    """glue-factory's balanced NLL of `[B, M+1, N+1]`: `(nll, nll_pos, nll_neg)` `[B]`.

    With `share_columns`, the positive term of (i, j) is `-log(k_j p_ij)` where
    `k_j` rows share column j: the assignment gives a column at most mass 1, so
    `1 / k_j` each is the best many-to-one prediction and costs 0.
    """
    la = log_assignment
    m, n = la.shape[1] - 1, la.shape[2] - 1
    posf = pos.to(la.dtype)
    inner = la[:, :m, :n]
    if share_columns:
        k = posf.sum(1, keepdim=True).clamp(min=1.0)  # [B, 1, N]
        inner = inner + k.log()
    num_pos = posf.sum((1, 2)).clamp(min=1.0)
    nll_pos = -(inner * posf).sum((1, 2)) / num_pos
    w0, w1 = unmatched0.to(la.dtype), unmatched1.to(la.dtype)
    neg = (la[:, :m, n] * w0).sum(1) + (la[:, m, :n] * w1).sum(1)
    nll_neg = -neg / (w0.sum(1) + w1.sum(1)).clamp(min=1.0)
    return balancing * nll_pos + (1 - balancing) * nll_neg, nll_pos, nll_neg


class AssignmentNLLLoss(nn.Module):
    """Assignment NLL with dustbins (matcher "H"), after LightGlue / glue-factory.

    Positives: `-log p_ij` for ground-truth pairs (many-to-one allowed, see
    :func:`assignment_nll`); negatives: `-log` of the row dustbin of real
    unmatched rows and of the column dustbin of real columns nobody matches.
    A column matched by several rows is not a negative. `nll_balancing` weighs
    positives vs negatives. With deep supervision and
    ``output["log_assignment_layers"]`` present, the loss is the weighted mean
    over layers, weight `gamma^(L-1-l)` (gamma=1: plain mean, LightGlue's default);
    ``output["confidence_logits"]`` (token confidence,
    :func:`~sga.losses.confidence.token_confidence_loss`) is added when present.

    Args:
        nll_balancing: weight of the positive term.
        deep_supervision: average over every layer's assignment.
        gamma: layer weight decay (1 = uniform).
        share_columns: many-to-one correction of the positive term.
        confidence_weight: weight of the token-confidence loss.
    """

    trains_assignment = True  # reads log_assignment: trains the dustbins

    def __init__(
        self,
        nll_balancing: float = 0.5,
        deep_supervision: bool = True,
        gamma: float = 1.0,
        share_columns: bool = True,
        confidence_weight: float = 1.0,
    ):
        super().__init__()
        self.nll_balancing, self.deep_supervision, self.gamma = (
            nll_balancing,
            deep_supervision,
            gamma,
        )
        self.share_columns, self.confidence_weight = share_columns, confidence_weight

    def forward(
        self, output: dict, matches0: Tensor, mask0: Tensor, mask1: Tensor
    ) -> dict[str, Tensor]:
        """Per-pair losses `[B]`: ``total``, ``assignment_nll`` (final layer),
        ``nll_pos``, ``nll_neg``, ``row_norm`` (mean row mass, diagnostics) and
        ``confidence`` when the matcher provides it.

        Args:
            output: matcher output with ``log_assignment`` `[B, M+1, N+1]`.
            matches0: `[B, M]` long, -1 = no match / padding.
            mask0: `[B, M]` bool; mask1: `[B, N]` bool.
        """
        pos, un0, un1 = gt_assignment(matches0, mask0, mask1)
        args = (pos, un0, un1, self.nll_balancing, self.share_columns)
        nll, nll_pos, nll_neg = assignment_nll(output["log_assignment"], *args)
        total = nll
        layers = output.get("log_assignment_layers")
        if self.deep_supervision and layers:
            n_l = len(layers)
            acc, wsum = torch.zeros_like(nll), 0.0
            for i, la in enumerate(layers):
                w = self.gamma ** (n_l - 1 - i)
                acc = acc + w * assignment_nll(la, *args)[0]
                wsum += w
            total = acc / wsum
        m0 = mask0.to(nll.dtype)
        row_mass = output["log_assignment"][:, :-1, :].exp().sum(-1)
        out = {
            "assignment_nll": nll,
            "nll_pos": nll_pos,
            "nll_neg": nll_neg,
            "row_norm": (row_mass * m0).sum(1) / m0.sum(1).clamp(min=1.0),
        }
        if "confidence_logits" in output and self.confidence_weight:
            out["confidence"] = token_confidence_loss(
                output["confidence_logits"],
                output["log_assignment_layers"][:-1],
                output["log_assignment"],
                mask0,
                mask1,
            )
            total = total + self.confidence_weight * out["confidence"]
        out["total"] = total
        return out


class InfoNCELoss(nn.Module):
    """Bidirectional InfoNCE (CLIP) over ground-truth matches (matcher "L").

    Logits are ``output["sim"]`` `[B, M, N]` (the matcher's scaled cosine), divided
    by `temperature` when one is given. Row direction: each matched real row i
    is a softmax classification over the real columns, target `m(i)`. Column
    direction: each real column j matched by rows `P(j)` (several rows under
    many-to-one) is a multi-positive softmax over the real rows,
    `-log sum_{i in P(j)} softmax_i(s_ij)`, so a column is satisfied when its mass
    lies on any of its true rows (and the loss is 0 for a perfect prediction).
    Each direction is averaged over its anchors, the two are averaged; pairs
    without matches give 0. Optionally adds `assignment_weight` times
    :class:`AssignmentNLLLoss` on ``output["log_assignment"]`` (this trains the
    dustbin scores, which InfoNCE alone never sees).

    Args:
        temperature: fixed/initial temperature; None = use ``sim`` as is.
        learn_temperature: make `temperature` learnable (log-parametrised).
        assignment_weight: weight of the extra assignment NLL term.
    """

    def __init__(
        self,
        temperature: float | None = None,
        learn_temperature: bool = False,
        assignment_weight: float = 0.0,
    ):
        super().__init__()
        if assignment_weight < 0:
            raise ValueError("assignment_weight must be >= 0")
        self.assignment_weight = assignment_weight
        self.log_temperature: Tensor | None
        if temperature is None:
            self.log_temperature = None
        elif learn_temperature:
            self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature)))
        else:
            self.register_buffer("log_temperature", torch.tensor(math.log(temperature)))
        self.nll = AssignmentNLLLoss(deep_supervision=False)

    @property
    def trains_assignment(self) -> bool:
        """Whether the loss reads ``log_assignment`` (and so trains dustbins)."""
        return self.assignment_weight > 0

    def forward(
        self, output: dict, matches0: Tensor, mask0: Tensor, mask1: Tensor
    ) -> dict[str, Tensor]:
        """Per-pair losses `[B]`: ``total``, ``infonce_row``, ``infonce_col`` (and
        ``assignment_nll`` with `assignment_weight`). Arguments as
        :meth:`AssignmentNLLLoss.forward`; needs ``output["sim"]``."""
        logits = output["sim"]
        if self.log_temperature is not None:
            logits = logits / self.log_temperature.exp()
        pos, _, _ = gt_assignment(matches0, mask0, mask1)
        valid = mask0.bool().unsqueeze(-1) & mask1.bool().unsqueeze(-2)
        s = logits.masked_fill(~valid, LOG_ZERO)
        posf = pos.to(s.dtype)
        row_has = pos.any(2).to(s.dtype)  # [B, M]
        row_term = -(F.log_softmax(s, 2) * posf).sum(2)  # one positive per row
        row = (row_term * row_has).sum(1) / row_has.sum(1).clamp(min=1.0)
        col_has = pos.any(1)  # [B, N]
        col_lp = F.log_softmax(s, 1).masked_fill(~pos, LOG_ZERO)
        col_term = (
            -torch.logsumexp(col_lp, dim=1) if s.shape[1] else col_has.to(s.dtype)
        )
        col_term = col_term.masked_fill(~col_has, 0.0)
        col = col_term.sum(1) / col_has.to(s.dtype).sum(1).clamp(min=1.0)
        out = {"infonce_row": row, "infonce_col": col, "total": (row + col) / 2}
        if self.assignment_weight:
            nll = self.nll(output, matches0, mask0, mask1)["total"]
            out["assignment_nll"] = nll
            out["total"] = out["total"] + self.assignment_weight * nll
        return out
