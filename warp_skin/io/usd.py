"""USD point caches out (the optional ``usd`` extra, usd-core): a UsdGeomMesh with time-sampled points.

The topology (face counts and indices) is written once; points, and normals when given, are written per
frame as time samples at the clip's frame rate. The stage's start/end time codes, time codes per second,
up axis and meters per unit are set, so Houdini, Maya, Blender and usdview play it at the right speed.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import UsageError, require

__all__ = ["write_usd"]


def write_usd(
    path,
    mesh,
    frames: Iterable[tuple[float, np.ndarray]],
    *,
    fps: float = 24.0,
    normals: Iterable[np.ndarray] | None = None,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    prim_path: str = "/Skin",
) -> int:
    """Write a point cache: ``frames`` yields ``(frame number, points [point_count, 3])``, or with a
    third item, a dict of that frame's ``normals`` and ``velocities`` (each [point_count, 3] or None).

    Args:
        path: ``.usd``, ``.usda`` or ``.usdc`` file, written atomically.
        mesh: a :class:`warp_skin.Mesh` (its ``faces`` are the topology).
        frames: ``(time code, points)`` pairs; time codes are frames at ``fps``.
        fps: time codes per second.
        normals: per frame, shape [point_count, 3] vertex normals (optional; or in ``frames``' dicts).
        up_axis: ``"Y"`` (glTF, Houdini, Maya) or ``"Z"``.
        meters_per_unit: the stage's linear unit.
        prim_path: where the mesh prim goes.

    Returns:
        the number of frames written.
    """
    require("pxr", "usd", "USD output")
    from pxr import Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        raise UsageError(f"{path}: USD files are .usd, .usda or .usdc")
    with atomic_path(path) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis.upper() == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        geometry = UsdGeom.Mesh.Define(stage, Sdf.Path(prim_path))
        stage.SetDefaultPrim(geometry.GetPrim())
        faces = np.asarray(mesh.faces, dtype=np.int32)
        geometry.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
        geometry.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
        geometry.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        points_attr = geometry.CreatePointsAttr()
        normals_attr = None
        normal_iter = iter(normals) if normals is not None else None
        if normal_iter is not None:
            normals_attr = geometry.CreateNormalsAttr()
            geometry.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        extent_attr = geometry.CreateExtentAttr()
        velocities_attr = None
        first = last = None
        count = 0
        for item in frames:
            time_code, points, extras = item if len(item) == 3 else (*item, {})
            points = np.asarray(points, dtype=np.float32)
            if points.shape != (len(mesh.points), 3):
                raise UsageError(f"frame {time_code:g}: {points.shape[0]} points for a mesh of {len(mesh.points)}")
            points_attr.Set(Vt.Vec3fArray.FromNumpy(points), time_code)
            extent_attr.Set(Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)])), time_code)
            frame_normals = next(normal_iter) if normal_iter is not None else extras.get("normals")
            if frame_normals is not None:
                if normals_attr is None:
                    normals_attr = geometry.CreateNormalsAttr()
                    geometry.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
                normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(frame_normals, dtype=np.float32)), time_code)
            if extras.get("velocities") is not None:
                if velocities_attr is None:
                    velocities_attr = geometry.CreateVelocitiesAttr()  # units per second, UsdGeomPointBased
                velocities_attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(extras["velocities"], np.float32)), time_code)
            first = time_code if first is None else min(first, time_code)
            last = time_code if last is None else max(last, time_code)
            count += 1
        if count == 0:
            raise UsageError(f"{path}: no frames to write")
        stage.SetStartTimeCode(first)
        stage.SetEndTimeCode(last)
        stage.GetRootLayer().Save()
        del stage
    return count
