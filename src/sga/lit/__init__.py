"""LightningModules, callbacks and loggers (models never import Lightning)."""

from sga.lit.alignment import AlignmentModule, PairModel

__all__ = ["AlignmentModule", "PairModel"]
