"""LightningModules and callbacks (the only place besides sga.fit that imports Lightning)."""

from sga.lit.alignment import AlignmentModule, PairModel

__all__ = ["AlignmentModule", "PairModel"]
