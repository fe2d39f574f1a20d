"""The package's exceptions: one root and a class per kind of fault, side by side, each a ``ValueError``.

The message always names what is at fault: the attribute, file, JSON path, accessor, parameter or device.

    WarpSkinError (ValueError)
    ├── CaptureError            capture data: pCapt, pCaptPath, pCaptData, weights, regions
    ├── FileFormatError         a file that is not what its name says, or is damaged (mesh, glTF, USD, JSON)
    │   └── GeometryFormatError a Houdini geometry file's JSON tree that is not as Houdini writes it
    ├── RigError                a rig, pose or transform that is malformed or does not fit the capture
    ├── ShapeError              blend shapes: targets, weights, shape files
    ├── DeviceError             a Warp device that is not here, or inputs on different devices
    ├── UsageError              a bad argument value (the library names parameters, the CLI flags)
    └── MissingPackageError     an optional package that is not installed (also an ImportError), naming
                                the extra that brings it

``except WarpSkinError`` catches every one of them; each kind can be caught alone.
"""

__all__ = [
    "CaptureError",
    "DeviceError",
    "FileFormatError",
    "GeometryFormatError",
    "MissingPackageError",
    "RigError",
    "ShapeError",
    "UsageError",
    "WarpSkinError",
    "require",
]


class WarpSkinError(ValueError):
    """Base of every error warp_skin raises for bad input; its message names what is at fault."""


class CaptureError(WarpSkinError):
    """Bad capture data; the message names the attribute, file or region at fault."""


class FileFormatError(WarpSkinError):
    """A file that cannot be read as its format (mesh, glTF, USD, capture, pose, rig): names the file."""


class GeometryFormatError(FileFormatError):
    """A Houdini geometry tree that is not as Houdini writes it; raised with the fault (and byte offset),
    and named by its file where the file is known."""


class RigError(WarpSkinError):
    """A rig, pose or transform that is malformed or does not fit the capture: names the bone or region."""


class ShapeError(WarpSkinError):
    """Blend shapes that do not fit: names the shape, target or weight."""


class DeviceError(WarpSkinError):
    """A Warp device that is not available here, or Warp inputs on different devices."""


class UsageError(WarpSkinError):
    """A bad argument value: names the parameter (on the command line, the option)."""


class MissingPackageError(WarpSkinError, ImportError):
    """An optional package is not installed: names it, what needs it and the extra that installs it."""


def require(module: str, extra: str, what: str):
    """Import ``module`` for ``what`` (``".bgeo.sc files"``), or raise :class:`MissingPackageError` naming
    the ``warp-skin[extra]`` that installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingPackageError(
            f"{what} need{'s' if not what.endswith('s') else ''} {module.split('.')[0]}: "
            f"pip install 'warp-skin[{extra}]'"
        ) from None
