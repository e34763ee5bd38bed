"""sga: 3D scene graph alignment (the OpenSGA reference implementation)."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["Aligner", "Relocalizer", "__version__"]


def __getattr__(name: str) -> Any:
    if name == "Aligner":  # lazy: `import sga` stays cheap
        from sga.pipelines.aligner import Aligner

        return Aligner
    if name == "Relocalizer":
        from sga.pipelines.relocalizer import Relocalizer

        return Relocalizer
    raise AttributeError(f"module 'sga' has no attribute {name!r}")
