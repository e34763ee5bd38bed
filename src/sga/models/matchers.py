"""Matchers: node descriptors of two graphs -> log-assignment with dustbins.
B: pairs, M/N: nodes of graph 0/1 (padded), D: width, L: layers.

Assignment contract (both matchers): ``log_assignment`` `[B, M+1, N+1]`, last row /
column = dustbin; ``exp`` of an interior entry is a match score in [0, 1], of a
dustbin entry a "no match" score in [0, 1]. For every real row i, ``exp`` of row i
of the `M x (N+1)` part sums to *at most* 1, and so does every real column j of the
`(M+1) x N` part. Entries of padded rows/columns and the corner are
:data:`~sga.models.assignment.LOG_ZERO` (exp = 0). Consumers (MNN, MCF, the
rerank score, ``sga.align``'s candidates) read the interior as scores and never
renormalise rows.

The maths of these assignments is :mod:`sga.models.assignment`.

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

from sga.models.assignment import (
    default_masks,
    dual_softmax_with_dustbin,
    log_optimal_transport,
)
from sga.models.lightglue_heads import (
    MatchAssignment,
    PrunedNodes,
    TokenConfidence,
    normalize_positions,
)
from sga.nn.attention import CrossBlock, SelfBlock, Tokens, key_mask
from sga.nn.linear import Linear
from sga.nn.positional import LearnableFourierPositionalEncoding

MAX_PRIOR_SCALE = 100.0  # cap of LightGlue3D's learned zero-shot prior scale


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
        mask0, mask1 = default_masks(desc0, desc1, mask0, mask1)
        d0 = F.normalize(desc0.masked_fill(~mask0.unsqueeze(-1), 0.0), dim=-1)
        d1 = F.normalize(desc1.masked_fill(~mask1.unsqueeze(-1), 0.0), dim=-1)
        scale = self.scale
        sim = scale * torch.einsum("bmd,bnd->bmn", d0, d1)
        la = dual_softmax_with_dustbin(
            sim, scale * self.dustbin[0], scale * self.dustbin[1], mask0, mask1
        )
        return _output(la, sim, mask0, mask1)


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
        mask0, mask1 = default_masks(desc0, desc1, mask0, mask1)
        m0 = self.final_proj(desc0.float().masked_fill(~mask0.unsqueeze(-1), 0.0))
        m1 = self.final_proj(desc1.float().masked_fill(~mask1.unsqueeze(-1), 0.0))
        sim = torch.einsum("bmd,bnd->bmn", m0, m1) / self.dim**0.5
        sim = sim.masked_fill(~(mask0.unsqueeze(-1) & mask1.unsqueeze(-2)), 0.0)
        la = log_optimal_transport(sim, self.bin_score, mask0, mask1, self.iters)
        return _output(la, sim, mask0, mask1)


class LightGlue3D(nn.Module):
    """LightGlue lifted to 3D (matcher "H").

    Positions are normalised per pair (:func:`normalize_positions`) and enter the
    self-attention through a learnable Fourier rotary encoding over 3D; each of
    the `layers` layers is a self block then a cross block. Every layer has a
    :class:`MatchAssignment` head; heads of earlier layers are evaluated for deep
    supervision (training, or ``return_layers=True``). LightGlue's two inference
    shortcuts are here, off by default, and run only at inference without
    ``return_layers``: with ``adaptive_depth`` the layers stop once the fraction
    of confident real tokens (over the whole batch: all pairs stop together)
    exceeds ``depth_confidence``; with ``point_pruning`` a confident node that
    the layer's matchability calls unmatched leaves the later layers (every
    pair of a batch prunes as it would alone). The token heads are trained by
    :func:`~sga.losses.confidence.token_confidence_loss`. On trained
    checkpoints they cut the matcher's time and move F1 by more than 0.005 on
    some test group (``bench/bench_adaptive.py``, docs/benchmarks.md), so
    neither is on by default.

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
        point_pruning: at inference, drop a node from the later layers once its
            token confidence passes the layer's threshold and its matchability
            is at most ``1 - width_confidence`` (LightGlue's rule); a dropped node
            is unmatched, its dustbin read from its matchability at that layer.
        width_confidence: see ``point_pruning``.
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
        point_pruning: bool = False,
        width_confidence: float = 0.99,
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
        self.point_pruning, self.width_confidence = point_pruning, width_confidence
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
            term included when on; 0 on padding and pruned nodes),
            ``matchability0`` `[B, M]`, ``matchability1`` `[B, N]` (sigmoid of
            the matchability logits, 0 on padding; a pruned node's from its
            last layer), ``stop_layer`` (int, layers run), ``desc0``/``desc1``
            (each node's last descriptors); with ``point_pruning`` at inference
            ``pruned0`` `[B, M]`, ``pruned1`` `[B, N]` (bool); with layers also
            ``log_assignment_layers`` (list of L `[B, M+1, N+1]`, last = final) and
            in training ``confidence_logits`` (per layer but the last, the token
            confidence logits `([B, M], [B, N])`: :mod:`sga.losses.confidence`).
        """
        mask0, mask1 = default_masks(desc0, desc1, mask0, mask1)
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
        infer = not self.training and not return_layers
        prune = self.point_pruning and infer
        pruned: PrunedNodes | None = None  # what pruning set aside, original layout
        act0, act1 = mask0, mask1  # the nodes still in play
        layers_la: list[Tensor] = []
        conf_logits: list[tuple[Tensor, Tensor]] = []
        stop = self.n_layers
        for i in range(self.n_layers):
            if m and n:
                x = self.self_blocks[i].packed(x, tokens, enc, am0, am1)
                x = self.cross_blocks[i].packed(x, tokens, am0, am1, has0, has1)
            elif m or n:  # one graph empty: self-attention only
                x = self.self_blocks[i].packed(x, tokens, enc, am0, am1)
            if i == self.n_layers - 1:
                break
            if return_layers:
                x0, x1 = tokens.pad(x)
                layers_la.append(self.log_assignment[i](x0, x1, mask0, mask1, bias)[0])
                if self.training:
                    conf_logits.append(self.token_confidence[i](x0, x1))
            if not (infer and num_real and (self.adaptive_depth or prune)):
                continue
            # LightGlue's rules on the packed tokens; pruned ones count as confident
            confident = self.token_confidence[i].token(x).squeeze(-1).sigmoid() > (
                self.confidence_threshold(i)
            )
            if self.adaptive_depth:
                unsure = int((~confident).sum())
                if 1.0 - unsure / num_real > self.depth_confidence:
                    stop = i + 1
                    break
            if prune:
                z = self.log_assignment[i].matchability(x).squeeze(-1)
                drop = confident & (torch.sigmoid(z) <= 1.0 - self.width_confidence)
                if bool(drop.any()):
                    if pruned is None:
                        pruned = PrunedNodes.start(tokens, x, z)
                    keep = ~drop
                    pruned.set_aside(x, z, keep)
                    tokens, x, enc = tokens.subset(keep), x[keep], enc[:, keep]
                    act0, act1 = tokens.masks(x.device)
                    am0, has0 = key_mask(act0)
                    am1, has1 = key_mask(act1)
                    if not x.shape[0]:  # every node pruned: nothing left to update
                        stop = i + 1
                        break
        x0, x1 = tokens.pad(x)
        la, sim, z0, z1 = self.log_assignment[stop - 1](x0, x1, act0, act1, bias)
        if prune:
            gone0, gone1 = mask0 & ~act0, mask1 & ~act1
        if pruned is not None:
            pruned.record(x)
            la, z0, z1, x0, x1 = pruned.restore(la, z0, z1, gone0, gone1, self.dustbins)
        out: dict = {
            "log_assignment": la,
            "sim": sim.masked_fill(~(act0.unsqueeze(-1) & act1.unsqueeze(-2)), 0.0),
            "matchability0": torch.sigmoid(z0) * mask0,
            "matchability1": torch.sigmoid(z1) * mask1,
            "stop_layer": stop,
            "desc0": x0,
            "desc1": x1,
        }
        if prune:
            out["pruned0"], out["pruned1"] = gone0, gone1
        if return_layers:
            out["log_assignment_layers"] = layers_la + [la]
            if self.training:  # read by sga.losses.confidence
                out["confidence_logits"] = conf_logits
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
