"""Deprecated: `python -m sga.register` is `python -m sga.evaluate_registration`
(this alias goes in the next release)."""

import warnings

from sga.evaluate_registration import main

if __name__ == "__main__":
    warnings.warn(
        "python -m sga.register is deprecated: use python -m sga.evaluate_registration",
        DeprecationWarning,
        stacklevel=1,
    )
    main()
