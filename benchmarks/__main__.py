"""``python -m benchmarks [--quick] [--out DIR] [--update-docs [--from ALL_JSON]]``: see :mod:`benchmarks.suite`."""

import sys

from .suite import main

if __name__ == "__main__":
    sys.exit(main())
