"""OpenUSD's UsdSkel (usd-core) as an outside reference for the tests (a helper module)."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt


def usdskel_skin(method, points, capture, xforms):
    """UsdSkel skinning with jointXforms = C . X (row vectors, as GfMatrix4d) and normalized weights."""
    used = capture.indices >= 0
    weights = np.where(used, capture.weights, 0.0).astype(np.float64)
    weights /= weights.sum(axis=1, keepdims=True)
    indices = np.where(used, capture.indices, 0)
    skinning = capture.rest_inverse @ xforms
    out = Vt.Vec3fArray.FromNumpy(np.asarray(points, dtype=np.float32))
    ok = UsdSkel.SkinPoints(
        method,
        Gf.Matrix4d(1.0),
        Vt.Matrix4dArray.FromNumpy(skinning),
        Vt.IntArray(indices.reshape(-1).tolist()),
        Vt.FloatArray(weights.astype(np.float32).reshape(-1).tolist()),
        capture.max_influences,
        out,
    )
    assert ok
    return np.asarray(out)


def baked(path, frames, by_path: bool = False) -> dict:
    """Every mesh (point-based) prim's points at each frame after ``UsdSkel.BakeSkinning`` of the stage, in
    world space: prim name (or path) -> shape [frames, N, 3]."""
    stage = Usd.Stage.Open(str(path))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.PointBased):
            based, cache = UsdGeom.PointBased(prim), UsdGeom.XformCache()
            rows = []
            for frame in frames:
                cache.SetTime(frame)
                world = np.array(cache.GetLocalToWorldTransform(prim))
                points = np.array(based.GetPointsAttr().Get(frame), dtype=np.float64)
                rows.append(points @ world[:3, :3] + world[3, :3])
            out[str(prim.GetPath()) if by_path else prim.GetName()] = np.stack(rows)
    return out
