"""Encoder + matcher over a batch of pairs. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.data import Batch

from sga.data.pair import dense_batch, to_dense
from sga.data.scene_graph import MODALITIES
from sga.models.baselines import cosine_matrix, normalized_concat


def prior_features(
    encoder: nn.Module, vl: Tensor | None, text: Tensor | None
) -> Tensor:
    """The zero-shot prior's node features `[n, Dv+Dt]` (VLM+Bert CosSim's)."""
    parts = [
        t
        for flag, t in (
            (getattr(encoder, "use_vl", True), vl),
            (getattr(encoder, "use_text", True), text),
        )
        if flag and t is not None
    ]
    if not parts:
        raise ValueError("the zero-shot prior needs VL or text features")
    return normalized_concat(parts)


def dense_prior_features(
    encoder: nn.Module,
    vl: Tensor | None,
    text: Tensor | None,
    index: Tensor,
    ptr: Tensor,
) -> Tensor:
    """:func:`prior_features` of a flat batch, padded per graph `[B, n, Dv+Dt]`."""
    return to_dense(prior_features(encoder, vl, text), index, ptr)[0]


def masked_prior(
    parts0: list[tuple[Tensor, Tensor]], parts1: list[tuple[Tensor, Tensor]]
) -> Tensor:
    """Zero-shot cosine `[B, M, N]` over the modalities both nodes carry.

    `parts0` holds one `(features [B, M, Dk], present [B, M])` per modality, in
    the same order as `parts1`. Entry (i, j) is the mean of the cosines of the
    modalities present at both i and j, 0 where they share none. With every
    feature present it equals the cosine of :func:`prior_features`.
    """
    num = den = None
    for (x0, p0), (x1, p1) in zip(parts0, parts1, strict=True):
        both = (p0.unsqueeze(-1) & p1.unsqueeze(-2)).float()  # [B, M, N]
        c = cosine_matrix(x0, x1) * both
        num = c if num is None else num + c
        den = both if den is None else den + both
    if num is None:
        raise ValueError("the zero-shot prior needs VL or text features")
    return num / den.clamp(min=1.0)


def uses_prior(matcher: nn.Module) -> bool:
    """Whether the matcher takes the zero-shot prior (LightGlue3D option)."""
    return bool(getattr(matcher, "zero_shot_prior", False))


class PairModel(nn.Module):
    """Encoder (shared by both graphs) + matcher: a batch of pairs -> scores.

    The plain-torch model behind :class:`AlignmentModule` and
    :class:`sga.Aligner`; it never imports Lightning. When the matcher takes the
    zero-shot prior (``LightGlue3D(zero_shot_prior=True)``), the VLM+Bert cosine
    `[B, M, N]` of the raw features the encoder uses is computed here and passed;
    where a batch marks features absent (`vl_mask0`, `text_mask1`, ... `[n]`
    bool, see :func:`sga.data.pair.drop_modalities`), the encoder gets the masks
    and the prior uses, per node pair, only the modalities both nodes carry
    (:func:`masked_prior`).

    Args:
        encoder: a :class:`sga.models.encoders.NodeEncoder`.
        matcher: :class:`sga.models.CosineMatcher` or :class:`sga.models.LightGlue3D`.
    """

    def __init__(self, encoder: nn.Module, matcher: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.matcher = matcher
        if uses_prior(matcher) and not (
            getattr(encoder, "use_vl", True) or getattr(encoder, "use_text", True)
        ):
            raise ValueError("the zero-shot prior needs an encoder using VL or text")

    @property
    def modalities(self) -> tuple[str, ...]:
        """The optional feature modalities (of vl, text) the encoder reads."""
        return tuple(getattr(self.encoder, "modalities", MODALITIES))

    @property
    def learn_missing(self) -> bool:
        """Whether the encoder reads absent features as such (``learn_missing``)."""
        return bool(getattr(self.encoder, "learn_missing", False))

    def _encode_both(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """Node descriptors of graph 0 `[n0, D]` and graph 1 `[n1, D]` from one
        encoder call on both flat graph sets at once (the encoder's input is a
        flat batch of graphs whose edges never cross; one call on twice the
        nodes runs about half the ops of two)."""
        n0 = batch["pos0"].shape[0]

        def both(key: str, fill: bool | None = None) -> Tensor | None:
            a, b = batch.get(f"{key}0"), batch.get(f"{key}1")
            if a is None and b is None:
                return None
            if a is None or b is None:  # one side's mask only: the other all present
                if fill is None:
                    raise ValueError(f"{key}0 and {key}1 must both be given or not")
                n = batch["pos1"].shape[0] if b is None else n0
                ref = a if b is None else b
                other = torch.full((n,), fill, dtype=torch.bool, device=ref.device)
                a, b = (a, other) if b is None else (other, b)
            return torch.cat([a, b])

        edge_index = torch.cat([batch["edge_index0"], batch["edge_index1"] + n0], 1)
        desc = self.encoder(
            both("pos"),
            edge_index,
            vl=both("vl"),
            text=both("text"),
            size=both("size"),
            vl_mask=both("vl_mask", fill=True),
            text_mask=both("text_mask", fill=True),
        )
        return desc[:n0], desc[n0:]

    def forward(self, batch: Batch) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Returns the matcher output (`log_assignment [B, M+1, N+1]`, ...) and the
        dense batch (`pos0 [B, M, 3]`, `mask0 [B, M]`, `matches0 [B, M]`, ...)."""
        dense = dense_batch(batch, keys=("pos",))
        prior = uses_prior(self.matcher)
        masked = any(f"{m}_mask{s}" in batch for m in MODALITIES for s in "01")
        feats: dict[str, Tensor] = {}
        parts: dict[str, list[tuple[Tensor, Tensor]]] = {}
        descs = self._encode_both(batch)
        for side in "01":
            masks = {m: batch.get(f"{m}_mask{side}") for m in MODALITIES}
            index, ptr = batch[f"pos{side}_batch"], batch[f"pos{side}_ptr"]
            dense[f"desc{side}"], present = to_dense(descs[int(side)], index, ptr)
            if prior and masked:
                parts[side] = [
                    (
                        to_dense(batch[f"{m}{side}"], index, ptr)[0],
                        present
                        if masks[m] is None
                        else to_dense(masks[m].bool(), index, ptr, fill=False)[0],
                    )
                    for m in self.modalities
                    if batch.get(f"{m}{side}") is not None
                ]
            elif prior:
                feats[side] = dense_prior_features(
                    self.encoder,
                    batch.get(f"vl{side}"),
                    batch.get(f"text{side}"),
                    index,
                    ptr,
                )
        kwargs: dict[str, Tensor] = {}
        if parts:
            kwargs["prior"] = masked_prior(parts["0"], parts["1"])
        elif feats:
            kwargs["prior"] = feats["0"] @ feats["1"].transpose(1, 2)  # [B, M, N]
        out = self.matcher(
            dense["desc0"],
            dense["desc1"],
            dense["pos0"],
            dense["pos1"],
            dense["mask0"],
            dense["mask1"],
            **kwargs,
        )
        return out, dense
