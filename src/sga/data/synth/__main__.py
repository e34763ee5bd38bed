"""`python -m sga.data.synth`: see :mod:`sga.data.synth.generate`."""

from sga.data.synth.cli import main

main()
