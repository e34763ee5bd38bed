"""Models: node encoders (FFN, T-GNN, DGSA), matchers (cosine, LightGlue3D, the
SG-Reg-style optimal transport), scene embedding. Plain torch modules, no Lightning."""

from sga.models.assignment import (
    LOG_ZERO,
    assignment_with_dustbins,
    dual_softmax_with_dustbin,
    log_optimal_transport,
    sigmoid_log_double_softmax,
)
from sga.models.encoders import DGSAEncoder, FFNEncoder, NodeEncoder, TGNNEncoder
from sga.models.matchers import (
    CosineMatcher,
    LightGlue3D,
    OptimalTransportMatcher,
    normalize_positions,
)
from sga.models.pair_model import PairModel
from sga.models.scene_embedding import SceneEmbedding

__all__ = [
    "LOG_ZERO",
    "CosineMatcher",
    "DGSAEncoder",
    "FFNEncoder",
    "LightGlue3D",
    "NodeEncoder",
    "OptimalTransportMatcher",
    "PairModel",
    "SceneEmbedding",
    "TGNNEncoder",
    "assignment_with_dustbins",
    "dual_softmax_with_dustbin",
    "log_optimal_transport",
    "normalize_positions",
    "sigmoid_log_double_softmax",
]
