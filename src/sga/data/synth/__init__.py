"""The calibrated synthetic ScanNet-SG generator.

``generate`` (:mod:`sga.data.synth.generate`) writes a dataset in the released or
the compact layout; :mod:`~sga.data.synth.presets` holds its parameters and
presets, :mod:`~sga.data.synth.room` furnishes rooms from the ScanNet label
vocabulary (``vocabulary.json``), :mod:`~sga.data.synth.render` renders frames,
scan graphs and subscans, :mod:`~sga.data.synth.scenes` makes one scene's graphs
and pairs, :mod:`~sga.data.synth.label_features` the label features,
:mod:`~sga.data.synth.writer` one scene's files. ``python -m sga.data.synth
--help`` is the command (:mod:`~sga.data.synth.cli`).
"""

from sga.data.synth.generate import generate

__all__ = ["generate"]
