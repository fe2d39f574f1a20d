"""USD point caches out, and read back (the optional ``usd`` extra, usd-core): a UsdGeomMesh with
time-sampled points.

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
from .mesh import part_windows

__all__ = ["read_point_cache", "vt_points", "write_usd"]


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
    from pxr import Usd, UsdGeom

    path = Path(path)
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        raise UsageError(f"{path}: USD files are .usd, .usda or .usdc")
    with atomic_path(path) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis.upper() == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        parts = _prims(stage, mesh, prim_path)
        normal_iter = iter(normals) if normals is not None else None
        first = last = None
        count = 0
        for item in frames:
            time_code, points, extras = item if len(item) == 3 else (*item, {})
            points = np.asarray(points, dtype=np.float32)
            if points.shape != (len(mesh.points), 3):
                raise UsageError(f"frame {time_code:g}: {points.shape[0]} points for a mesh of {len(mesh.points)}")
            frame_normals = next(normal_iter) if normal_iter is not None else extras.get("normals")
            velocities = extras.get("velocities")
            for part in parts:
                part.write(time_code, points, frame_normals, velocities)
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


class _Prim:
    """One mesh prim of a point cache: its points ``first .. first + count`` of the whole mesh's."""

    def __init__(self, stage, path: str, faces: np.ndarray, first: int, count: int):
        from pxr import Sdf, UsdGeom, Vt

        self.first, self.count = first, count
        self.geometry = UsdGeom.Mesh.Define(stage, Sdf.Path(path))
        local = np.asarray(faces, dtype=np.int32).reshape(-1, 3) - first
        self.geometry.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(local), 3, dtype=np.int32)))
        self.geometry.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(local.reshape(-1)))
        self.geometry.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        self.points_attr = self.geometry.CreatePointsAttr()
        self.extent_attr = self.geometry.CreateExtentAttr()
        self.normals_attr = self.velocities_attr = None

    def write(self, time_code, points, normals, velocities) -> None:
        from pxr import UsdGeom

        window = slice(self.first, self.first + self.count)
        values = _vt_copy(points[window])
        self.points_attr.Set(values, time_code)
        self.extent_attr.Set(UsdGeom.PointBased.ComputeExtent(values), time_code)
        if normals is not None:
            if self.normals_attr is None:
                self.normals_attr = self.geometry.CreateNormalsAttr()
                self.geometry.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            self.normals_attr.Set(_vt_copy(np.asarray(normals)[window]), time_code)
        if velocities is not None:
            if self.velocities_attr is None:
                self.velocities_attr = self.geometry.CreateVelocitiesAttr()  # units per second
            self.velocities_attr.Set(_vt_copy(np.asarray(velocities)[window]), time_code)


def _prims(stage, mesh, prim_path: str) -> list:
    """The cache's mesh prims: one at ``prim_path``, or one a part of a mesh made of several
    (``mesh.parts``): a part named by a prim path (a USD scene's) keeps it, any other goes under
    ``prim_path`` as a valid, unique prim name. The default prim is the first part's root."""
    from pxr import Sdf, Tf

    if not mesh.parts:
        ((_, first, count, faces),) = part_windows(mesh)
        prim = _Prim(stage, prim_path, faces, first, count)
        stage.SetDefaultPrim(prim.geometry.GetPrim())
        return [prim]
    used, prims = set(), []
    for name, first, count, faces in part_windows(mesh):
        path = str(name)
        if not (path.startswith("/") and Sdf.Path.IsValidPathString(path)):
            identifier = Tf.MakeValidIdentifier(str(name)) or "mesh"
            path = f"{prim_path}/{identifier}"
        base, k = path, 1
        while path in used:
            path, k = f"{base}_{k}", k + 1
        used.add(path)
        prims.append(_Prim(stage, path, faces, first, count))
    root = Sdf.Path(prims[0].geometry.GetPath()).GetPrefixes()[0]
    stage.SetDefaultPrim(stage.GetPrimAtPath(root))
    return prims


def _vt_copy(values: np.ndarray):
    """A fresh Vt.Vec3fArray holding ``values`` [count, 3] (as float32): one memcpy (or one cast) into the
    array USD keeps, where FromNumpy converts element by element."""
    array, storage = vt_points(len(values))
    np.copyto(storage, values, casting="same_kind")
    return array


def vt_points(count: int):
    """(a fresh Vt.Vec3fArray of ``count`` points, a writable float32 numpy view [count, 3] of its
    storage): the kernel writes the frame straight into the array USD keeps, no copy (FromNumpy copies
    element by element). Safe because the array is new and not yet shared: Vt's arrays are copy-on-write, and
    once set on an attribute this one is never written again."""
    import ctypes

    from pxr import Vt

    values = Vt.Vec3fArray(count)
    if count == 0:
        return values, np.zeros((0, 3), dtype=np.float32)
    address = np.asarray(values).__array_interface__["data"][0]
    view = np.ctypeslib.as_array((ctypes.c_float * (3 * count)).from_address(address)).reshape(count, 3)
    return values, view


def read_point_cache(path) -> tuple[list[float], np.ndarray, np.ndarray]:
    """A USD point cache's frames: every point-based prim's points (Mesh, Points, curves) in world space,
    the prims one after another in stage order, at the time codes the sampled ones share (a prim without
    samples holds still), as usd-core's ``UsdSkel.BakeSkinning`` and point-cache exporters write them.

    Returns:
        (time codes, points [frames, point_count, 3] float64, triangles [T, 3] int64: the Mesh prims'
        polygons fan-triangulated).

    Raises:
        FileFormatError: no point-based prim, no time samples, prims sampled at different times or with a
            changing point count (naming the prim and time).
    """
    require("pxr", "usd", "reading USD point caches")
    from pxr import Usd, UsdGeom

    from ..errors import FileFormatError
    from .usd_diagnostics import UsdDiagnostics, usd_message

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    _diagnostics = UsdDiagnostics()  # usd-core's messages kept off stderr while the cache is read
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as error:  # usd-core raises Tf errors of its own kind
        raise FileFormatError(f"{path}: not a USD stage usd-core can open: {usd_message(error)}") from None
    meshes = [UsdGeom.PointBased(prim) for prim in stage.Traverse() if prim.IsA(UsdGeom.PointBased)]
    if not meshes:
        raise FileFormatError(f"{path}: no point-based prim (Mesh, Points, curves) to read points from")
    sampled = [(mesh, list(mesh.GetPointsAttr().GetTimeSamples())) for mesh in meshes]
    sampled = [(mesh, samples) for mesh, samples in sampled if samples]
    if not sampled:
        raise FileFormatError(f"{path}: no prim's points have time samples (not a cache)")
    times = sampled[0][1]
    for mesh, samples in sampled[1:]:
        if samples != times:
            raise FileFormatError(f"{path}: {mesh.GetPath()}: sampled at other times than {sampled[0][0].GetPath()}")
    frames, faces, offset = [], [], 0
    cache = UsdGeom.XformCache()
    for mesh in meshes:  # a prim without samples holds still (its transform may move it)
        polygons = UsdGeom.Mesh(mesh.GetPrim()) if mesh.GetPrim().IsA(UsdGeom.Mesh) else None
        counts = np.asarray(polygons.GetFaceVertexCountsAttr().Get() or [] if polygons else [], dtype=np.int64)
        corners = np.asarray(polygons.GetFaceVertexIndicesAttr().Get() or [] if polygons else [], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else np.zeros(0, np.int64)
        fans = [
            np.stack([np.full(c - 2, corners[s]), corners[s + 1 : s + c - 1], corners[s + 2 : s + c]], axis=1)
            for s, c in zip(starts, counts, strict=True)
            if c >= 3
        ]
        rows = []
        for time in times:
            points = np.asarray(mesh.GetPointsAttr().Get(time), dtype=np.float64)
            if rows and len(points) != len(rows[0]):
                raise FileFormatError(
                    f"{path}: {mesh.GetPath()}: {len(points)} points at time {time:g}, {len(rows[0])} at {times[0]:g} "
                    "(a changing topology)"
                )
            cache.SetTime(time)
            world = np.array(cache.GetLocalToWorldTransform(mesh.GetPrim()))
            rows.append(points @ world[:3, :3] + world[3, :3])
        frames.append(np.stack(rows))
        if fans:
            faces.append(np.concatenate(fans) + offset)
        offset += len(rows[0])
    return (
        [float(t) for t in times],
        np.concatenate(frames, axis=1),
        (np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)),
    )
