from .matching import (
    AssignmentNLLLoss,
    InfoNCELoss,
    assignment_nll,
    gt_assignment,
)
from .triplet import TripletLoss

__all__ = [
    "AssignmentNLLLoss",
    "InfoNCELoss",
    "TripletLoss",
    "assignment_nll",
    "gt_assignment",
]
