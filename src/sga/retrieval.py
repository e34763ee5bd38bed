"""Deprecated: `python -m sga.retrieval` is `python -m sga.evaluate_retrieval`
(this alias goes in the next release)."""

import warnings

from sga.evaluate_retrieval import main

if __name__ == "__main__":
    warnings.warn(
        "python -m sga.retrieval is deprecated: use python -m sga.evaluate_retrieval",
        DeprecationWarning,
        stacklevel=1,
    )
    main()
