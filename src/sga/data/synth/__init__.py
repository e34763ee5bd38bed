"""The calibrated synthetic ScanNet-SG generator.

``generate`` (:mod:`sga.data.synth.generate`) writes a dataset in the released
layout; :mod:`~sga.data.synth.presets` holds its parameters and presets,
:mod:`~sga.data.synth.room` furnishes rooms from the ScanNet label vocabulary
(``vocabulary.json``), :mod:`~sga.data.synth.render` renders frames, scan graphs
and subscans. ``python -m sga.data.synth --help`` is the command.
"""

from sga.data.synth.generate import generate, main

__all__ = ["generate", "main"]
