"""Skinned characters out: :data:`EXPORTERS` maps an output's suffix to the writer of that format, and
:func:`export_skinned` writes a source's skins through it. What every format writes is made once, in
:mod:`.character`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import UsageError
from .character import ExportReport

__all__ = ["EXPORTERS", "ExportReport", "export_skinned"]


def _export_usd(*args, **kwargs):
    from .usd_skel import export_usd_skel

    return export_usd_skel(*args, **kwargs)


def _export_gltf(*args, **kwargs):
    from .gltf import export_gltf

    return export_gltf(*args, **kwargs)


EXPORTERS: dict[str, Callable[..., ExportReport]] = {
    ".usd": _export_usd,
    ".usda": _export_usd,
    ".usdc": _export_usd,
    ".glb": _export_gltf,
    ".gltf": _export_gltf,
}
"""Output suffix -> the writer of a skinned character in that format."""


def export_skinned(
    source,
    path,
    frames=None,
    *,
    fps: float | None = None,
    method: str = "linear",
    clips: Sequence[str] | None = None,
    hierarchy: bool = True,
) -> ExportReport:
    """Write ``source``'s skins as a skinned character, in the format ``path``'s suffix names
    (:data:`EXPORTERS`: a UsdSkel asset for ``.usd``/``.usda``/``.usdc``, glTF for ``.glb``/``.gltf``).

    Args:
        source: a pose source (:class:`~warp_skin.pipeline.animation.RigSource`,
            :class:`~warp_skin.pipeline.animation.GltfSource`, :class:`~warp_skin.pipeline.animation.UsdSource`,
            :class:`~warp_skin.pipeline.animation.PoseSequenceSource`, ...).
        path: the file to write, atomically; missing folders created.
        frames: frame numbers to sample; None is the source's own range.
        fps: frames per second; None is the source's (24 without one).
        method: ``"linear"`` or ``"dual_quaternion"`` (UsdSkel only: glTF skins linearly).
        clips: a glTF source's clips to write (glTF holds many; UsdSkel one); None: the source's own.
        hierarchy: keep the source's joint hierarchy (glTF nodes, a KineFX capture's ``capt_parents``);
            False: every joint a root (world-space joints, which hold what a parent's changing
            non-uniform scale would shear in its children).
    """
    suffix = Path(path).suffix.lower()
    writer = EXPORTERS.get(suffix)
    if writer is None:
        raise UsageError(f"path: {path}: a skinned character is {', '.join(EXPORTERS)}")
    return writer(source, path, frames, fps=fps, method=method, clips=clips, hierarchy=hierarchy)
