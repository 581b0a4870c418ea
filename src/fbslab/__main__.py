"""``python -m fbslab ...``: the same as the ``fbslab`` console script."""

import sys

from .cli import main

sys.exit(main())
