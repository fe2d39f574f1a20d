"""``python -m warp_skin.cli``: the ``warp-skin`` command."""

import sys

from .commands import main

sys.exit(main())
