"""The ``warp-skin`` command: argparse, flag checks, progress and the one-line errors (see :mod:`.commands`)."""

from .commands import main

__all__ = ["main"]
