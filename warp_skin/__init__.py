"""warp_skin: Houdini-style capture and skin deformation with NVIDIA Warp kernels.

``import warp_skin`` is light: the capture model loads at once; Warp, trimesh, pygltflib and pxr load on
first use of the names that need them, and Warp is initialized only when a kernel first runs. Importing
or using the library changes no ``wp.config`` value and no file descriptor of the host process.
"""

from __future__ import annotations

import importlib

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
from .model.capture import Capture

__version__ = "0.1.0"

# Public name -> the module that defines it; imported on first access (PEP 562).
_LAZY = {
    "METHODS": "device.options",
    "Deformer": "device.deformer",
    "deform": "device.deformer",
    "deform_normals": "device.deformer",
    "deform_vectors": "device.deformer",
    "load_capture": "io.files",
    "save_capture": "io.files",
    "load_pose": "io.files",
    "save_pose": "io.files",
    "Rig": "model.rig",
    "capture_regions": "device.capturing",
    "capture_proximity": "device.capturing",
    "animate": "pipeline.animation",
    "weight_colors": "pipeline.animation",
    "load_gltf": "pipeline.gltf_scene",
    "load_usd": "io.usd_scene",
    "deform_gltf": "pipeline.animation",
    "put_capture": "device.skinning",
    "BlendShapes": "model.shapes",
    "Crowd": "device.crowd",
    "load_shapes": "io.shape_files",
    "save_shapes": "io.shape_files",
    "animate_to_files": "pipeline.cluster",
    "AnimateJob": "pipeline.job",
    "open_source": "pipeline.job",
    "export_skinned": "export.skinned",
    "export_usd_skel": "export.usd_skel",
    "export_gltf": "export.gltf",
    "decompose": "decomposition.solve",
    "Decomposition": "decomposition.solve",
    "SkinModel": "device.skinning",
    "write_usd": "io.usd",
    "Mesh": "io.mesh",
    "load_mesh": "io.mesh",
    "save_mesh": "io.mesh",
    "Skeleton": "io.houdini",
    "load_skeleton": "io.houdini",
    "save_skeleton": "io.houdini",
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
_SUBMODULES = {"weights": "device.weights"}


def __getattr__(name: str):
    if name in _SUBMODULES:
        module = importlib.import_module(f".{_SUBMODULES[name]}", __name__)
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
