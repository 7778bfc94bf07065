"""``python -m ndp_il.cli``: the ``ndp-il`` command."""

import sys

from ndp_il.cli import main

sys.exit(main())
