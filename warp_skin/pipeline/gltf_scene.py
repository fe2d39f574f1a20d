"""``warp_skin.load_gltf``: a glTF asset that also deforms itself (``asset.deform(animation, time)``).

The reader (:mod:`warp_skin.io.gltf`) knows no kernels; this subclass adds the deformation through
:func:`warp_skin.pipeline.animation.deform_gltf`. It keeps no device data: each call makes its deformer,
so a sequence of frames is faster through ``gltf_deformers`` + ``deform_gltf`` or ``warp-skin animate``.
"""

from __future__ import annotations

from pathlib import Path

from ..io.gltf import GltfAsset
from ..io.gltf import load_gltf as read_gltf

__all__ = ["GltfScene", "load_gltf"]


class GltfScene(GltfAsset):
    """A :class:`~warp_skin.io.gltf.GltfAsset` with :meth:`deform`."""

    def deform(self, animation: str | None = None, time: float = 0.0, *, device=None) -> list:
        """Every mesh at ``time`` seconds of a clip (None: the nodes' rest transforms): a list of shape
        [point_count, 3] arrays, one per mesh in :attr:`meshes` order, in world space as a viewer draws them."""
        from .animation import deform_gltf

        return deform_gltf(self, animation, time, device=device)


def load_gltf(path: str | Path) -> GltfScene:
    """Read a ``.glb`` / ``.gltf`` file (see :func:`warp_skin.io.gltf.load_gltf`) as a :class:`GltfScene`."""
    return read_gltf(path, asset_type=GltfScene)
