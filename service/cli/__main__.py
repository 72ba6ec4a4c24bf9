"""``python -m service.cli``: the ``igbt`` command line."""

import sys

from service.cli import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
