from .accumulators import MatchingMetrics
from .matching import (
    DEFAULT_EMPTY,
    EMPTY,
    EMPTY_MEANING,
    many_to_one_mask,
    matching_metrics_per_sample,
)

__all__ = [
    "DEFAULT_EMPTY",
    "EMPTY",
    "EMPTY_MEANING",
    "MatchingMetrics",
    "many_to_one_mask",
    "matching_metrics_per_sample",
]
