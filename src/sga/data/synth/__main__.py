"""`python -m sga.data.synth`: see :mod:`sga.data.synth.generate`."""

from sga.data.synth.generate import main

main()
