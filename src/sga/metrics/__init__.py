"""Metrics: the paper's node-matching accuracy, precision, recall and F1."""

from sga.metrics.matching import (
    MatchingMetrics,
    many_to_one_mask,
    matching_metrics_per_sample,
)

__all__ = ["MatchingMetrics", "many_to_one_mask", "matching_metrics_per_sample"]
