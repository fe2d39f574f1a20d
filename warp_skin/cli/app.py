"""The ``warp-skin`` command line: the parser (each command family adds its own subcommands), signals
and the one-line errors.

The CLI is the only part of the package that prints, exits or looks at the terminal. Bad input ends in
one line on stderr, ``warp-skin: error: ...``, and exit status 2, with no traceback and nothing written:
every file is written to a temporary name and renamed into place, so an existing output is never
clobbered by a failed run.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings

import numpy as np

from ..errors import WarpSkinError
from . import animate, convert, deform, export, info, skeleton, weights
from .options import _check_options, _in_flags, _OneLineParser

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog="warp-skin",
        description="Deform skin meshes by Houdini capture attributes (pCapt, pCaptPath, pCaptData) with Warp.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"warp-skin {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)

    for family in (info, deform, animate, convert, skeleton, export, weights):
        family.add_parser(commands)
    return parser


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every open temporary file is removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, 1 when frames failed, 2 for bad input, 130/143
    when interrupted or terminated)."""
    parser = build_parser()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    args = None
    try:
        args = parser.parse_args(argv)
        _check_options(args, parser)
        # The one-line contract: numpy's floating-point warnings and Python warnings are not the user's
        # message; every value they warn of is checked where it is used and refused by name.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            return args.run(args)
    except _Terminated:
        print("warp-skin: error: terminated", file=sys.stderr)
        return 143
    except WarpSkinError as error:
        print(f"warp-skin: error: {_in_flags(str(error), parser, args)}", file=sys.stderr)
        return 2
    except OSError as error:
        where = f"{error.filename}: " if getattr(error, "filename", None) else ""
        print(f"warp-skin: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warp-skin: error: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
