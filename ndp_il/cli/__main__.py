"""``python -m ndp_il.cli``: the ``ndp-il`` command."""

import sys

from ndp_il.cli import main

if __name__ == "__main__":  # spawned evaluation workers import this module too
    sys.exit(main())
