"""Losses: InfoNCE and assignment NLL for matching, triplet for scene embeddings."""

from sga.losses.matching import (
    AssignmentNLLLoss,
    InfoNCELoss,
    assignment_nll,
    gt_assignment,
)
from sga.losses.triplet import TripletLoss

__all__ = [
    "AssignmentNLLLoss",
    "InfoNCELoss",
    "TripletLoss",
    "assignment_nll",
    "gt_assignment",
]
