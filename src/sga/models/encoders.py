"""Node encoders of one graph side. N: nodes, E: edges, Dv/Dt: vl/text dims, W: width,
D: output dim."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sga.nn.dgsa import DGSAConv, neighbour_table
from sga.nn.triplet_conv import TripletConv, anticlockwise_triplets


class NodeEncoder(nn.Module):
    """Base: initial node features `c_i = [FFN(size) || vl || text]` -> width W.

    Each feature source is switchable (the paper's feature ablation); the size
    FFN has one hidden layer. Subclasses add context and an output head.

    With ``learn_missing`` (an addition to the paper), a node whose VL or text
    feature is absent (its `vl_mask`/`text_mask` entry is False) gets a learned
    "missing" vector in place of that feature, so a graph without visual
    features is not read as one whose features are zeros. Train it with modality
    dropout (:class:`sga.lit.AlignmentModule`'s ``modality_dropout``).

    Args:
        vl_dim: vision-language feature width Dv (256 for GroundingDINO).
        text_dim: text feature width Dt (384 SBERT; 768 in the JSON maps).
        use_vl: use the vision-language features.
        use_text: use the text features.
        use_size: use the bounding-box size through the size FFN.
        width: internal width W.
        out_dim: descriptor width D.
        size_hidden: hidden and output width of the size FFN.
        learn_missing: learn a "missing" vector for absent VL / text features.
    """

    def __init__(
        self,
        vl_dim: int = 256,
        text_dim: int = 384,
        use_vl: bool = True,
        use_text: bool = True,
        use_size: bool = True,
        width: int = 512,
        out_dim: int = 512,
        size_hidden: int = 64,
        learn_missing: bool = False,
    ):
        super().__init__()
        if not (use_vl or use_text or use_size):
            raise ValueError("at least one of use_vl, use_text, use_size is needed")
        self.vl_dim, self.text_dim = vl_dim, text_dim
        self.use_vl, self.use_text, self.use_size = use_vl, use_text, use_size
        self.width, self.out_dim = width, out_dim
        self.size_ffn = (
            nn.Sequential(
                nn.Linear(3, size_hidden),
                nn.ReLU(),
                nn.Linear(size_hidden, size_hidden),
            )
            if use_size
            else None
        )
        in_dim = use_size * size_hidden + use_vl * vl_dim + use_text * text_dim
        self.input_proj = nn.Sequential(nn.Linear(in_dim, width), nn.LayerNorm(width))
        self.learn_missing = learn_missing
        # the learned stand-ins of absent features (small: they start near zero)
        self.missing_vl = self._missing(learn_missing and use_vl, vl_dim)
        self.missing_text = self._missing(learn_missing and use_text, text_dim)

    @staticmethod
    def _missing(on: bool, dim: int) -> nn.Parameter | None:
        return nn.Parameter(0.02 * torch.randn(dim)) if on else None

    @property
    def modalities(self) -> tuple[str, ...]:
        """The optional feature modalities this encoder reads (of vl, text)."""
        return tuple(m for m in ("vl", "text") if getattr(self, f"use_{m}"))

    def initial_features(
        self,
        vl: Tensor | None,
        text: Tensor | None,
        size: Tensor | None,
        vl_mask: Tensor | None = None,
        text_mask: Tensor | None = None,
    ) -> Tensor:
        """`c_i` projected to width `[N, W]`; raises if an enabled feature is None,
        or if a mask `[N]` marks absent features and ``learn_missing`` is off."""
        parts: list[Tensor] = []
        for flag, name, t, dim, mask in (
            (self.use_size, "size", size, 3, None),
            (self.use_vl, "vl", vl, self.vl_dim, vl_mask),
            (self.use_text, "text", text, self.text_dim, text_mask),
        ):
            if not flag:
                continue
            if t is None:
                raise ValueError(f"{type(self).__name__} uses {name} but got None")
            if t.shape[-1] != dim:
                raise ValueError(f"{name} has width {t.shape[-1]}, expected {dim}")
            if name == "size":
                t = self.size_ffn(t)
                parts.append(t)
                continue
            missing = getattr(self, f"missing_{name}")
            if missing is not None:
                # always through torch.where, so that the stand-in takes part in
                # every step (DDP needs every parameter used)
                keep = (
                    torch.ones(t.shape[0], dtype=torch.bool, device=t.device)
                    if mask is None
                    else mask.bool()
                )
                t = torch.where(keep.unsqueeze(-1), t, missing.to(t.dtype))
            elif mask is not None and not bool(mask.all()):
                raise ValueError(
                    f"{type(self).__name__} got nodes without {name} features"
                    " but was built without learn_missing"
                )
            parts.append(t)
        return self.input_proj(torch.cat(parts, dim=-1))

    def forward(
        self,
        pos: Tensor,
        edge_index: Tensor,
        vl: Tensor | None = None,
        text: Tensor | None = None,
        size: Tensor | None = None,
        vl_mask: Tensor | None = None,
        text_mask: Tensor | None = None,
    ) -> Tensor:
        """Node descriptors `[N, D]` of a flat batch of graphs.

        Args:
            pos: positions `[N, 3]`.
            edge_index: `[2, E]` (row 0 = neighbour j, row 1 = centre i); edges never
                cross graphs.
            vl: vision-language features `[N, Dv]` or None.
            text: text features `[N, Dt]` or None.
            size: box sizes `[N, 3]` or None.
            vl_mask: `[N]` bool, False where a node has no VL feature (its row of
                `vl` is ignored); None = all present.
            text_mask: `[N]` bool, the same for text.
        """
        raise NotImplementedError


def _head(width_in: int, width: int, out_dim: int, dropout: float) -> nn.Sequential:
    """Projection FFN with one hidden layer."""
    return nn.Sequential(
        nn.Linear(width_in, width),
        nn.ReLU(),
        nn.Dropout(dropout),
        nn.Linear(width, out_dim),
    )


class FFNEncoder(NodeEncoder):
    """No context: an FFN of the initial node features (the paper's "H FFN").

    Args:
        layers: hidden layers of the FFN (>= 1).
        dropout: dropout between layers.
        vl_dim: vision-language feature width (see :class:`NodeEncoder`).
        text_dim: text feature width.
        use_vl: use the vision-language features.
        use_text: use the text features.
        use_size: use the box size.
        width: internal width.
        out_dim: descriptor width.
        size_hidden: size FFN width.
        learn_missing: learn stand-ins for absent VL / text features.
    """

    def __init__(
        self,
        vl_dim: int = 256,
        text_dim: int = 384,
        use_vl: bool = True,
        use_text: bool = True,
        use_size: bool = True,
        width: int = 512,
        out_dim: int = 512,
        size_hidden: int = 64,
        layers: int = 2,
        dropout: float = 0.1,
        learn_missing: bool = False,
    ):
        super().__init__(
            vl_dim=vl_dim,
            text_dim=text_dim,
            use_vl=use_vl,
            use_text=use_text,
            use_size=use_size,
            width=width,
            out_dim=out_dim,
            size_hidden=size_hidden,
            learn_missing=learn_missing,
        )
        blocks: list[nn.Module] = []
        for _ in range(max(layers, 1) - 1):
            blocks += [
                nn.Linear(self.width, self.width),
                nn.ReLU(),
                nn.Dropout(dropout),
            ]
        self.mlp = nn.Sequential(
            *blocks, _head(self.width, self.width, self.out_dim, dropout)
        )

    def forward(
        self,
        pos: Tensor,
        edge_index: Tensor,
        vl: Tensor | None = None,
        text: Tensor | None = None,
        size: Tensor | None = None,
        vl_mask: Tensor | None = None,
        text_mask: Tensor | None = None,
    ) -> Tensor:
        """Node descriptors `[N, D]` (positions and edges are ignored)."""
        return self.mlp(self.initial_features(vl, text, size, vl_mask, text_mask))


class _ContextEncoder(NodeEncoder):
    """Shared body of the graph encoders: `layers` context layers of `conv_cls`
    over the initial features, then the head `FFN([c~ || c])`.

    Subclasses set `conv_cls` and build the per-graph neighbourhood structure in
    :meth:`neighbourhood` (computed once, used by every layer).
    """

    conv_cls: type[nn.Module]

    def __init__(
        self,
        vl_dim: int = 256,
        text_dim: int = 384,
        use_vl: bool = True,
        use_text: bool = True,
        use_size: bool = True,
        width: int = 512,
        out_dim: int = 512,
        size_hidden: int = 64,
        heads: int = 8,
        layers: int = 4,
        dropout: float = 0.1,
        pe_dim: int = 32,
        pe_scale: float = 10.0,
        learn_missing: bool = False,
    ):
        super().__init__(
            vl_dim=vl_dim,
            text_dim=text_dim,
            use_vl=use_vl,
            use_text=use_text,
            use_size=use_size,
            width=width,
            out_dim=out_dim,
            size_hidden=size_hidden,
            learn_missing=learn_missing,
        )
        self.convs = nn.ModuleList(
            self.conv_cls(self.width, heads, dropout, pe_dim=pe_dim, pe_scale=pe_scale)
            for _ in range(layers)
        )
        self.head = _head(2 * self.width, self.width, self.out_dim, dropout)

    def neighbourhood(self, pos: Tensor, edge_index: Tensor, n: int) -> object:
        """Index structure the context layers share (one per forward)."""
        raise NotImplementedError

    def forward(
        self,
        pos: Tensor,
        edge_index: Tensor,
        vl: Tensor | None = None,
        text: Tensor | None = None,
        size: Tensor | None = None,
        vl_mask: Tensor | None = None,
        text_mask: Tensor | None = None,
    ) -> Tensor:
        """Node descriptors `[N, D]` (see :meth:`NodeEncoder.forward`)."""
        c0 = self.initial_features(vl, text, size, vl_mask, text_mask)
        hood = self.neighbourhood(pos, edge_index, c0.shape[0])
        c = c0
        for conv in self.convs:
            c = conv(c, pos, edge_index, hood)
        return self.head(torch.cat([c, c0], dim=-1))


class DGSAEncoder(_ContextEncoder):
    """Distance-gated spatial attention encoder (the paper's "DGSA").

    `layers` :class:`~sga.nn.DGSAConv` layers, then `FFN([c~ || c])`. Invariant
    to rigid motions of `pos` (it sees only distances).

    Args:
        heads: attention heads per layer.
        layers: DGSAConv layers.
        dropout: attention and head dropout.
        pe_dim: distance encoding width.
        pe_scale: distance scale before the sinusoidal encoding.
        vl_dim: vision-language feature width (see :class:`NodeEncoder`).
        text_dim: text feature width.
        use_vl: use the vision-language features.
        use_text: use the text features.
        use_size: use the box size.
        width: internal width.
        out_dim: descriptor width.
        size_hidden: size FFN width.
        learn_missing: learn stand-ins for absent VL / text features.
    """

    conv_cls = DGSAConv

    def neighbourhood(self, pos: Tensor, edge_index: Tensor, n: int) -> Tensor:
        """Padded neighbour table of the triplet attention."""
        return neighbour_table(edge_index, n)


class TGNNEncoder(_ContextEncoder):
    """Triplet GNN after SG-Reg (the paper's "T-GNN"): yaw-invariant only.

    Args:
        heads: attention heads per layer.
        layers: :class:`~sga.nn.triplet_conv.TripletConv` layers.
        dropout: attention and head dropout.
        pe_dim: distance / angle encoding width.
        pe_scale: distance scale before the sinusoidal encoding.
        vl_dim: vision-language feature width (see :class:`NodeEncoder`).
        text_dim: text feature width.
        use_vl: use the vision-language features.
        use_text: use the text features.
        use_size: use the box size.
        width: internal width.
        out_dim: descriptor width.
        size_hidden: size FFN width.
        learn_missing: learn stand-ins for absent VL / text features.
    """

    conv_cls = TripletConv

    def neighbourhood(
        self, pos: Tensor, edge_index: Tensor, n: int
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Anticlockwise (xy-plane) neighbour triplets of each centre."""
        return anticlockwise_triplets(pos, edge_index, n)
