"""Skinned characters out: a source's skins, their capture and their animation written as a UsdSkel
asset that a UsdSkel reader (usdview, ``UsdSkel.BakeSkinning``, Omniverse) deforms itself.

The layout, one SkelRoot for the source:

- ``/<root>`` (``SkelRoot``, the stage's default prim);
- ``/<root>/<skin>_skeleton`` (``Skeleton``) per skin: one joint per capture region (the ``pCaptPath``
  entry made a prim name), all of them roots (a capture's regions carry no hierarchy); ``bindTransforms``
  are the regions' capture-time world transforms (the inverse of ``pCaptData``'s matrix) with each
  joint's scale at the first frame taken out, and ``restTransforms`` the same;
- ``/<root>/<skin>_skeleton/animation`` (``SkelAnimation``): each joint's world transform at every frame,
  its first frame's scale taken out (UsdSkel keeps scales in half precision: a scale that does not change
  is then written as 1, exactly), as translations, rotations and scales; time code = frame;
- ``/<root>/<skin>`` (``Mesh``): the rest points, triangles and point normals, bound to its skeleton
  with ``primvars:skel:jointIndices`` / ``jointWeights`` (vertex, elementSize K, the weights
  normalized), an identity ``skel:geomBindTransform`` and ``skel:skinningMethod`` (``dualQuaternion``
  for ``method="dual_quaternion"``).

Blend shapes become ``BlendShape`` prims under their mesh, in-betweens kept, with their weights at every
frame on the SkelAnimation. What a SkelAnimation cannot hold is refused by name, never approximated: a
region transform with shear (UsdSkel decomposes into translate, rotate, scale) and an object transform
of a source (the joints are written in world space). A point no region weighs (its weights sum to 0)
stays at rest, as the kernels leave it: it is bound to one more joint, ``rest``, that never moves.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, make_folders
from ..errors import UsageError, require

__all__ = ["ExportReport", "export_usd_skel"]

USD_EXPORT_SUFFIXES = (".usd", ".usda", ".usdc")
"""The UsdSkel assets :func:`export_usd_skel` writes."""

SHEAR_TOLERANCE = 1e-5
"""Largest difference, relative to the matrix's size, between a joint transform and its translate,
rotate, scale recomposition as UsdSkel stores it (float32 translations and rotations, half scales)."""


@dataclass
class ExportReport:
    """What :func:`export_usd_skel` wrote: the file, each skin's prim paths, the frames."""

    path: Path
    meshes: list[str] = field(default_factory=list)
    skeletons: list[str] = field(default_factory=list)
    frames: list[float] = field(default_factory=list)


def _prim_name(text: str, taken: set[str]) -> str:
    """``text`` as a USD prim name (letters, digits, ``_``; not starting with a digit), unique in ``taken``."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", str(text)).strip("_") or "mesh"
    if name[0].isdigit():
        name = f"_{name}"
    unique, n = name, 1
    while unique in taken:
        unique, n = f"{name}_{n}", n + 1
    taken.add(unique)
    return unique


def _influences(capture) -> tuple[np.ndarray, np.ndarray, bool]:
    """(joint indices [N, K] int32, weights [N, K] float32 normalized, whether a point needs the rest
    joint): unused slots (index -1) get joint 0 at weight 0; a point of no weight gets the rest joint
    (index ``region_count``) at weight 1."""
    indices = np.asarray(capture.indices, dtype=np.int64)
    weights = np.where(indices >= 0, np.asarray(capture.weights, dtype=np.float64), 0.0)
    weights = np.maximum(weights, 0.0)
    totals = weights.sum(axis=1)
    unweighted = totals <= 0
    weights = weights / np.where(unweighted, 1.0, totals)[:, None]
    indices = np.where(indices >= 0, indices, 0)
    if unweighted.any():
        indices[unweighted, 0] = capture.region_count
        weights[unweighted, 0] = 1.0
    return indices.astype(np.int32), weights.astype(np.float32), bool(unweighted.any())


def _scale_matrices(xforms: np.ndarray) -> np.ndarray:
    """shape [R, 4, 4]: each transform's scale as a matrix, ``diag(s, 1)`` with ``s`` its 3x3's row lengths
    (row vectors: the scale applies first), one of them negative for a mirroring transform."""
    linear = xforms[:, :3, :3]
    scales = np.linalg.norm(linear, axis=2)
    scales = np.where(scales > 0, scales, 1.0)
    scales[:, 0] *= np.where(np.linalg.det(linear) < 0, -1.0, 1.0)
    matrices = np.tile(np.eye(4), (len(xforms), 1, 1))
    matrices[:, [0, 1, 2], [0, 1, 2]] = scales
    return matrices


def _check_decomposable(xforms: np.ndarray, recomposed: np.ndarray, joints: list[str], where: str) -> None:
    """Refuse the frame if a joint's transform is not its translate/rotate/scale recomposition (shear)."""
    scale = np.maximum(np.abs(xforms).max(axis=(1, 2)), 1.0)
    error = np.abs(xforms - recomposed).max(axis=(1, 2)) / scale
    worst = int(np.argmax(error))
    if error[worst] > SHEAR_TOLERANCE:
        raise UsageError(
            f"{where}: joint {joints[worst]!r} has a transform a SkelAnimation cannot hold (shear, or a changing "
            f"scale half precision rounds: its translate/rotate/scale is {error[worst]:.2g} of its size away)"
        )


def _write_shapes(stage, prim, binding, animation, shapes, frames: list, weights_of: list) -> None:
    """A skin's blend shapes as UsdSkel BlendShape prims under its mesh (in-betweens kept; sparse offsets
    kept where every target of a shape moves the same points, dense otherwise), bound to the mesh, and
    their weights at every frame on the animation (0 where the source does not animate them)."""
    from pxr import Usd, UsdSkel, Vt

    count = shapes.point_count
    names, targets, taken = [], [], set()
    for shape in shapes.shapes:
        token = _prim_name(shape.name, taken)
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
    for frame, weights in zip(frames, weights_of, strict=True):
        row = np.zeros(len(names)) if weights is None else shapes.resolve_weights(weights)[0]
        attribute.Set(Vt.FloatArray.FromNumpy(np.asarray(row, dtype=np.float32)), Usd.TimeCode(frame))


def export_usd_skel(source, path, frames=None, *, fps: float | None = None, method: str = "linear") -> ExportReport:
    """Write ``source``'s skins as a UsdSkel asset (see the module docstring for its layout).

    Args:
        source: a pose source (:class:`~warp_skin.pipeline.animation.RigSource`,
            :class:`~warp_skin.pipeline.animation.GltfSource`,
            :class:`~warp_skin.pipeline.animation.PoseSequenceSource`, ...): its ``skins`` and
            ``poses(frame)``.
        path: the asset to write (``.usd``, ``.usda``, ``.usdc``), atomically; missing folders created.
        frames: frame numbers (time codes) to sample; None is the source's own range.
        fps: the stage's time codes (and frames) per second; None is the source's (24 without one).
        method: ``"linear"`` or ``"dual_quaternion"``, written as each mesh's ``skel:skinningMethod``
            (a skin whose file names its own method keeps it).

    Returns:
        an :class:`ExportReport`.
    """
    require("pxr", "usd", "UsdSkel export")
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    path = Path(path)
    if path.suffix.lower() not in USD_EXPORT_SUFFIXES:
        raise UsageError(f"path: {path}: a UsdSkel asset is .usd, .usda or .usdc")
    if method not in ("linear", "dual_quaternion"):
        raise UsageError(f"method: {method!r} (a UsdSkel asset skins by 'linear' or 'dual_quaternion')")
    frame_list = [float(f) for f in (source.default_frames() if frames is None else frames)]
    if not frame_list:
        raise UsageError("frames: no frames to export")
    fps = float(fps or getattr(source, "fps", None) or 24.0)
    poses = {frame: source.poses(frame) for frame in frame_list}  # every pose checked before a file is made
    shape_weights = {
        frame: source.shape_weights(frame) if hasattr(source, "shape_weights") else [None] * len(source.skins)
        for frame in frame_list
    }
    for frame, pose in poses.items():
        for skin, (_, object_xform) in zip(source.skins, pose, strict=True):
            if object_xform is not None and not np.allclose(object_xform, np.eye(4)):
                raise UsageError(
                    f"{skin.name}: frame {frame:g} has an object transform, which a SkelAnimation of "
                    "world-space joints cannot hold"
                )
    report = ExportReport(path=path, frames=frame_list)
    make_folders(path)
    with atomic_path(path) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        stage.SetStartTimeCode(frame_list[0])
        stage.SetEndTimeCode(frame_list[-1])
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        root = UsdSkel.Root.Define(stage, "/" + _prim_name(getattr(source, "name", "character"), set()))
        stage.SetDefaultPrim(root.GetPrim())
        taken: set[str] = set()
        for number, skin in enumerate(source.skins):
            name = _prim_name(skin.name, taken)
            taken.add(f"{name}_skeleton")
            capture, mesh = skin.capture, skin.mesh
            joint_names: set[str] = set()
            joints = [_prim_name(p, joint_names) for p in capture.paths]
            indices, weights, needs_rest = _influences(capture)
            bind = np.linalg.inv(np.asarray(capture.rest_inverse, dtype=np.float64))
            xforms = np.stack([capture.resolve_xforms(poses[frame][number][0]) for frame in frame_list])
            if needs_rest:
                joints.append(_prim_name("rest", joint_names))
                bind = np.concatenate([bind, np.eye(4)[None]])
                xforms = np.concatenate([xforms, np.broadcast_to(np.eye(4), (len(frame_list), 1, 4, 4))], axis=1)
            # A joint's scale at the first frame moves into its bind transform: the skinning transforms
            # inv(bind) . joint are unchanged, and the scales left to the animation (half precision in
            # UsdSkel) are 1 where they do not change.
            held = _scale_matrices(xforms[0])
            bind = np.linalg.inv(held) @ bind
            xforms = np.linalg.inv(held)[None] @ xforms
            skel_path = root.GetPath().AppendChild(f"{name}_skeleton")
            skeleton = UsdSkel.Skeleton.Define(stage, skel_path)
            skeleton.CreateJointsAttr(Vt.TokenArray(joints))
            skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind))
            skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind))
            animation = UsdSkel.Animation.Define(stage, skel_path.AppendChild("animation"))
            animation.CreateJointsAttr(Vt.TokenArray(joints))
            UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
            translations_attr = animation.CreateTranslationsAttr()
            rotations_attr = animation.CreateRotationsAttr()
            scales_attr = animation.CreateScalesAttr()
            for frame, frame_xforms in zip(frame_list, xforms, strict=True):
                matrices = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(frame_xforms, dtype=np.float64))
                translations, rotations, scales = UsdSkel.DecomposeTransforms(matrices)
                recomposed = np.array(UsdSkel.MakeTransforms(translations, rotations, scales))
                _check_decomposable(frame_xforms, recomposed, joints, f"{skin.name}: frame {frame:g}")
                time = Usd.TimeCode(frame)
                translations_attr.Set(translations, time)
                rotations_attr.Set(rotations, time)
                scales_attr.Set(scales, time)
            prim = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild(name))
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
            binding = UsdSkel.BindingAPI.Apply(prim.GetPrim())
            binding.CreateSkeletonRel().SetTargets([skel_path])
            size = indices.shape[1]
            binding.CreateJointIndicesPrimvar(False, size).Set(Vt.IntArray.FromNumpy(indices.reshape(-1)))
            binding.CreateJointWeightsPrimvar(False, size).Set(Vt.FloatArray.FromNumpy(weights.reshape(-1)))
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
            skin_method = skin.method if method == "linear" and skin.method else method
            binding.CreateSkinningMethodAttr(
                UsdSkel.Tokens.dualQuaternion if skin_method == "dual_quaternion" else UsdSkel.Tokens.classicLinear
            )
            if skin.shapes is not None:
                weights_of = [shape_weights[frame][number] for frame in frame_list]
                _write_shapes(stage, prim, binding, animation, skin.shapes, frame_list, weights_of)
            report.meshes.append(str(prim.GetPath()))
            report.skeletons.append(str(skel_path))
        stage.GetRootLayer().Save()
        del stage
    return report
