"""The ``warp-skin`` command: argparse, flag checks, progress and the one-line errors (see :mod:`.app`)."""

from .app import main

__all__ = ["main"]
