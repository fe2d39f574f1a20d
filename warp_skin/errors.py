"""The package's exceptions: one base, a class per kind of fault, every one a ``ValueError``.

The message always names what is at fault: the attribute, file, JSON path, accessor, option or device.

    WarpSkinError (ValueError)
    └── CaptureError            capture data: pCapt, pCaptPath, pCaptData, ... (and, see below, the rest)
        ├── FileFormatError     a file that is not what its name says, or is damaged (mesh, glTF, USD, JSON)
        ├── RigError            a rig or pose that does not fit (bones, channels, regions, transforms)
        ├── DeviceError         a Warp device that is not here, or inputs on different devices
        └── UsageError          a bad argument or command-line option

Before these classes existed every error was a ``CaptureError``; the others derive from it so that
``except CaptureError`` keeps catching everything it caught. New code can catch ``WarpSkinError`` (all of
them) or one kind.
"""

from __future__ import annotations

__all__ = ["CaptureError", "DeviceError", "FileFormatError", "RigError", "UsageError", "WarpSkinError"]


class WarpSkinError(ValueError):
    """Base of every error warp_skin raises for bad input; its message names what is at fault."""


class CaptureError(WarpSkinError):
    """Bad capture data; the message names the attribute, file or region at fault."""


class FileFormatError(CaptureError):
    """A file that cannot be read as its format (mesh, glTF, USD, capture, pose, rig): names the file."""


class RigError(CaptureError):
    """A rig, pose or transform that is malformed or does not fit the capture: names the bone or region."""


class DeviceError(CaptureError):
    """A Warp device that is not available here, or Warp inputs on different devices."""


class UsageError(CaptureError):
    """A bad argument value or command-line option: names the argument."""
