"""`python -m sga.index`: :mod:`sga.index.cli`."""

from sga.index.cli import main

if __name__ == "__main__":
    main()
