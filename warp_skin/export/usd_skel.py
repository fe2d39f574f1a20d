"""Skinned characters as UsdSkel assets, which a UsdSkel reader (usdview, ``UsdSkel.BakeSkinning``,
Omniverse) deforms itself: the joints, influences and frames of :func:`~warp_skin.export.character.character`.

The layout, one SkelRoot for the source:

- ``/<root>`` (``SkelRoot``, the stage's default prim);
- ``/<root>/<skin>_skeleton`` (``Skeleton``) per skin: its joints as paths of the hierarchy
  (``root/child``; all roots without one); ``bindTransforms`` the joints' world-space bind transforms,
  ``restTransforms`` the same relative to each parent;
- ``/<root>/<skin>_skeleton/animation`` (``SkelAnimation``): each joint's transform relative to its
  parent at every frame as translations, rotations and scales; time code = frame;
- ``/<root>/<skin>`` (``Mesh``): the rest points, triangles, point normals and ``primvars:st`` (UVs a
  point, where the source has them), bound to its skeleton
  with ``primvars:skel:jointIndices`` / ``jointWeights`` (vertex, elementSize K), an identity
  ``skel:geomBindTransform`` and ``skel:skinningMethod`` (``dualQuaternion`` for
  ``method="dual_quaternion"``).

Blend shapes become ``BlendShape`` prims under their mesh, in-betweens kept, with their weights at every
frame on the SkelAnimation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path, make_folders
from ..errors import UsageError, require
from .character import ExportReport, character, check_decomposable, local_xforms, prim_name

__all__ = ["USD_EXPORT_SUFFIXES", "export_usd_skel"]

USD_EXPORT_SUFFIXES = (".usd", ".usda", ".usdc")
"""The UsdSkel assets :func:`export_usd_skel` writes."""


def _joint_paths(joints: list[str], parents: np.ndarray) -> list[str]:
    """UsdSkel's joint tokens: each joint's path from its root (``root/child``); parents come first."""
    paths: list[str] = []
    for joint, parent in zip(joints, parents, strict=True):
        paths.append(joint if parent < 0 else f"{paths[parent]}/{joint}")
    return paths


def _write_shapes(stage, prim, binding, animation, shapes, frames: list, rows: np.ndarray) -> None:
    """A skin's blend shapes as UsdSkel BlendShape prims under its mesh (in-betweens kept; sparse offsets
    kept where every target of a shape moves the same points, dense otherwise), bound to the mesh, and
    their weights at every frame on the animation (0 where the source does not animate them)."""
    from pxr import Usd, UsdSkel, Vt

    count = shapes.point_count
    names, targets, taken = [], [], set()
    for shape in shapes.shapes:
        token = prim_name(shape.name, taken)
        primary = next((t for t in shape.targets if t.weight == 1.0), None)
        if primary is None:
            raise UsageError(f"{shape.name}: a blend shape without its primary target (weight 1) cannot be written")
        sparse = all(
            t.indices is not None and primary.indices is not None and np.array_equal(t.indices, primary.indices)
            for t in shape.targets
        )

        def offsets(target, values, sparse=sparse):
            values = np.asarray(values, dtype=np.float32).reshape(-1, 3)
            if sparse or target.indices is None:
                return Vt.Vec3fArray.FromNumpy(values)
            dense = np.zeros((count, 3), dtype=np.float32)
            dense[np.asarray(target.indices, dtype=np.int64)] = values
            return Vt.Vec3fArray.FromNumpy(dense)

        blend = UsdSkel.BlendShape.Define(stage, prim.GetPath().AppendChild(token))
        blend.CreateOffsetsAttr(offsets(primary, primary.offsets))
        if sparse:
            blend.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(primary.indices, dtype=np.int32)))
        if primary.normal_offsets is not None:
            blend.CreateNormalOffsetsAttr(offsets(primary, primary.normal_offsets))
        for k, target in enumerate(t for t in shape.targets if t is not primary):
            inbetween = blend.CreateInbetween(f"inbetween_{k}")
            inbetween.SetWeight(float(target.weight))
            inbetween.SetOffsets(offsets(target, target.offsets))
            if target.normal_offsets is not None:
                inbetween.SetNormalOffsets(offsets(target, target.normal_offsets))
        names.append(token)
        targets.append(blend.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    animation.CreateBlendShapesAttr(Vt.TokenArray(names))
    attribute = animation.CreateBlendShapeWeightsAttr()
    for frame, row in zip(frames, rows, strict=True):
        attribute.Set(Vt.FloatArray.FromNumpy(np.asarray(row, dtype=np.float32)), Usd.TimeCode(frame))


def export_usd_skel(
    source, path, frames=None, *, fps: float | None = None, method: str = "linear", clips=None, hierarchy: bool = True
) -> ExportReport:
    """Write ``source``'s skins as a UsdSkel asset (see the module docstring for its layout).

    Args:
        source: a pose source (:class:`~warp_skin.pipeline.animation.RigSource`,
            :class:`~warp_skin.pipeline.animation.GltfSource`, :class:`~warp_skin.pipeline.animation.UsdSource`,
            :class:`~warp_skin.pipeline.animation.PoseSequenceSource`, ...): its ``skins`` and
            ``poses(frame)``.
        path: the asset to write (``.usd``, ``.usda``, ``.usdc``), atomically; missing folders created.
        frames: frame numbers (time codes) to sample; None is the source's own range.
        fps: the stage's time codes (and frames) per second; None is the source's (24 without one).
        method: ``"linear"`` or ``"dual_quaternion"``, written as each mesh's ``skel:skinningMethod``
            (a skin whose file names its own method keeps it).
        clips: a glTF source's clip to write, as a one-name list (a SkelAnimation is one clip); None: the
            source's own.
        hierarchy: keep the source's joint hierarchy; False: every joint a root.

    Returns:
        an :class:`~warp_skin.export.character.ExportReport`.
    """
    require("pxr", "usd", "UsdSkel export")
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    path = Path(path)
    if path.suffix.lower() not in USD_EXPORT_SUFFIXES:
        raise UsageError(f"path: {path}: a UsdSkel asset is .usd, .usda or .usdc")
    if method not in ("linear", "dual_quaternion"):
        raise UsageError(f"method: {method!r} (a UsdSkel asset skins by 'linear' or 'dual_quaternion')")
    if clips is not None and len(clips) != 1:
        raise UsageError(f"clips: a UsdSkel asset holds one clip; {len(clips)} asked for (export one a file)")
    skins, (clip,) = character(source, frames, clips, hierarchy=hierarchy)
    frame_list = clip.frames
    fps = float(fps or getattr(source, "fps", None) or 24.0)
    report = ExportReport(path=path, frames=frame_list, clips={clip.name: frame_list})
    make_folders(path)
    with atomic_path(path) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        stage.SetStartTimeCode(frame_list[0])
        stage.SetEndTimeCode(frame_list[-1])
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        root = UsdSkel.Root.Define(stage, "/" + prim_name(getattr(source, "name", "character"), set()))
        stage.SetDefaultPrim(root.GetPrim())
        for number, track in enumerate(skins):
            skin, joints, mesh = track.skin, track.joints, track.skin.mesh
            skel_path = root.GetPath().AppendChild(f"{track.name}_skeleton")
            skeleton = UsdSkel.Skeleton.Define(stage, skel_path)
            tokens = _joint_paths(joints, track.parents)
            skeleton.CreateJointsAttr(Vt.TokenArray(tokens))
            skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(track.bind))
            rest = local_xforms(track.bind, track.parents)
            skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest))
            animation = UsdSkel.Animation.Define(stage, skel_path.AppendChild("animation"))
            animation.CreateJointsAttr(Vt.TokenArray(tokens))
            UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
            translations_attr = animation.CreateTranslationsAttr()
            rotations_attr = animation.CreateRotationsAttr()
            scales_attr = animation.CreateScalesAttr()
            for frame, frame_xforms in zip(frame_list, local_xforms(clip.xforms[number], track.parents), strict=True):
                matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(frame_xforms, dtype=np.float64))
                translations, rotations, scales = UsdSkel.DecomposeTransforms(matrices)
                recomposed = np.array(UsdSkel.MakeTransforms(translations, rotations, scales))
                check_decomposable(frame_xforms, recomposed, joints, f"{skin.name}: frame {frame:g}")
                time = Usd.TimeCode(frame)
                translations_attr.Set(translations, time)
                rotations_attr.Set(rotations, time)
                scales_attr.Set(scales, time)
            prim = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild(track.name))
            points = np.asarray(mesh.points, dtype=np.float32)
            faces = np.asarray(mesh.faces, dtype=np.int32).reshape(-1, 3)
            prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
            prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
            prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
            prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            if len(points):
                prim.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
            if mesh.has_point_normals:
                prim.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.normals, dtype=np.float32)))
                prim.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            if skin.uvs is not None:
                st = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
                    "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
                )
                st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(skin.uvs, dtype=np.float32)))
            binding = UsdSkel.BindingAPI.Apply(prim.GetPrim())
            binding.CreateSkeletonRel().SetTargets([skel_path])
            size = track.indices.shape[1]
            binding.CreateJointIndicesPrimvar(False, size).Set(Vt.IntArray.FromNumpy(track.indices.reshape(-1)))
            binding.CreateJointWeightsPrimvar(False, size).Set(Vt.FloatArray.FromNumpy(track.weights.reshape(-1)))
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
            skin_method = skin.method if method == "linear" and skin.method else method
            binding.CreateSkinningMethodAttr(
                UsdSkel.Tokens.dualQuaternion if skin_method == "dual_quaternion" else UsdSkel.Tokens.classicLinear
            )
            if skin.shapes is not None:
                _write_shapes(stage, prim, binding, animation, skin.shapes, frame_list, clip.shape_weights[number])
            report.meshes.append(str(prim.GetPath()))
            report.skeletons.append(str(skel_path))
        stage.GetRootLayer().Save()
        del stage
    return report
