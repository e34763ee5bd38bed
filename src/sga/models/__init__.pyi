from .assignment import (
    LOG_ZERO,
    assignment_with_dustbins,
    dual_softmax_with_dustbin,
    log_optimal_transport,
    sigmoid_log_double_softmax,
)
from .encoders import DGSAEncoder, FFNEncoder, NodeEncoder, TGNNEncoder
from .lightglue_heads import normalize_positions
from .matchers import CosineMatcher, LightGlue3D, OptimalTransportMatcher
from .pair_model import PairModel
from .scene_embedding import SceneEmbedding

__all__ = [
    "CosineMatcher",
    "DGSAEncoder",
    "FFNEncoder",
    "LOG_ZERO",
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
