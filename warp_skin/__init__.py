"""warp_skin: Houdini-style capture and skin deformation with NVIDIA Warp kernels.

``import warp_skin`` is light: the capture model loads at once; Warp, trimesh, pygltflib and pxr load on
first use of the names that need them, and Warp is initialized only when a kernel first runs. Importing
or using the library changes no ``wp.config`` value and no file descriptor of the host process.
"""

from __future__ import annotations

import importlib

from .capture import Capture
from .deformer import METHODS, Deformer, deform, deform_normals, deform_vectors
from .errors import (
    CaptureError,
    DeviceError,
    FileFormatError,
    GeometryFormatError,
    MissingPackageError,
    RigError,
    ShapeError,
    UsageError,
    WarpSkinError,
)

__version__ = "0.1.0"

# Public name -> the module that defines it; imported on first access (PEP 562).
_LAZY = {
    "load_capture": "files",
    "save_capture": "files",
    "load_pose": "files",
    "save_pose": "files",
    "Rig": "rig",
    "capture_regions": "capturing",
    "capture_proximity": "capturing",
    "animate": "animation",
    "weight_colors": "animation",
    "load_gltf": "gltf",
    "put_capture": "skinning",
    "BlendShapes": "shapes",
    "Crowd": "crowd",
    "load_shapes": "shapes",
    "save_shapes": "shapes",
    "animate_to_files": "cluster",
    "AnimateJob": "cluster",
    "SkinModel": "skinning",
    "write_usd": "usd",
    "Mesh": "mesh",
    "load_mesh": "mesh",
    "save_mesh": "mesh",
    "Skeleton": "houdini",
    "load_skeleton": "houdini",
    "save_skeleton": "houdini",
}

__all__ = [
    "METHODS",
    "Capture",
    "CaptureError",
    "Deformer",
    "DeviceError",
    "FileFormatError",
    "GeometryFormatError",
    "MissingPackageError",
    "RigError",
    "ShapeError",
    "UsageError",
    "WarpSkinError",
    "__version__",
    "deform",
    "deform_normals",
    "deform_vectors",
    *sorted(_LAZY),
    "weights",
]


# Public submodules, imported on first access (``ws.weights.limit(...)``).
_SUBMODULES = ("weights",)


def __getattr__(name: str):
    if name in _SUBMODULES:
        module = importlib.import_module(f".{name}", __name__)
        globals()[name] = module
        return module
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'warp_skin' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module_name}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
