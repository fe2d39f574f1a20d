"""``python -m warp_skin.cli``: the ``warp-skin`` command."""

import sys

from .app import main

sys.exit(main())
