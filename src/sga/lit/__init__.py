"""LightningModules, callbacks and loggers (models never import Lightning)."""

from sga.lit.alignment import AlignmentModule, PairModel
from sga.lit.retrieval import RetrievalModule

__all__ = ["AlignmentModule", "PairModel", "RetrievalModule"]
