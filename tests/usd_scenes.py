"""UsdSkel scenes built with usd-core for the tests, each using some of the features real files use (a
helper module; usd-core must be importable)."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

JOINTS = ["hip", "hip/knee", "hip/knee/ankle", "hip/knee/ankle/toe"]


def _rotation(axis: str, degrees: float) -> Gf.Matrix4d:
    vector = {"x": Gf.Vec3d(1, 0, 0), "y": Gf.Vec3d(0, 1, 0), "z": Gf.Vec3d(0, 0, 1)}[axis]
    return Gf.Matrix4d().SetRotate(Gf.Rotation(vector, degrees))


def grid_mesh(stage, path: str, rows: int = 12, columns: int = 5, height: float = 3.0) -> UsdGeom.Mesh:
    """A vertical strip of quads from y = 0 to ``height`` (points numbered row by row)."""
    xs = np.linspace(-0.5, 0.5, columns)
    ys = np.linspace(0.0, height, rows)
    points = np.array([(x, y, 0.1 * np.sin(3 * x + y)) for y in ys for x in xs])
    faces = [
        (r * columns + c, r * columns + c + 1, (r + 1) * columns + c + 1, (r + 1) * columns + c)
        for r in range(rows - 1)
        for c in range(columns - 1)
    ]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([4] * len(faces))
    mesh.CreateFaceVertexIndicesAttr([i for face in faces for i in face])
    return mesh


def skeleton(stage, path: str, joints=JOINTS, spacing: float = 1.0) -> UsdSkel.Skeleton:
    """A chain of joints ``spacing`` apart along y, bind pose = rest pose."""
    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(joints)
    local = [Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 0 if i == 0 else spacing, 0)) for i in range(len(joints))]
    world, current = [], Gf.Matrix4d(1)
    for matrix in local:
        current = matrix * current
        world.append(Gf.Matrix4d(current))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
    return skel


def animation(stage, path: str, joints, times, *, rigid: bool = True, seed: int = 0) -> UsdSkel.Animation:
    """Joint rotations (and, unless rigid, scales) sampled at ``times``."""
    rng = np.random.default_rng(seed)
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(joints)
    translations = anim.CreateTranslationsAttr()
    rotations = anim.CreateRotationsAttr()
    scales = anim.CreateScalesAttr()
    for time in times:
        translations.Set(Vt.Vec3fArray([Gf.Vec3f(0, 0 if i == 0 else 1.0, 0) for i in range(len(joints))]), time)
        quats = []
        for _ in joints:
            axis = Gf.Vec3d(*rng.normal(size=3)).GetNormalized()
            quats.append(Gf.Quatf(Gf.Rotation(axis, float(rng.uniform(-40, 40))).GetQuat()))
        rotations.Set(Vt.QuatfArray(quats), time)
        if rigid:
            scales.Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(joints)), time)
        else:
            scales.Set(Vt.Vec3hArray([Gf.Vec3h(*rng.uniform(0.8, 1.25, size=3)) for _ in joints]), time)
    return anim


def bind(mesh_prim, *, joint_indices, joint_weights, element_size: int, interpolation: str = "vertex", joints=None):
    binding = UsdSkel.BindingAPI.Apply(mesh_prim)
    binding.CreateJointIndicesPrimvar(interpolation == "constant", element_size).Set(Vt.IntArray(joint_indices))
    binding.CreateJointWeightsPrimvar(interpolation == "constant", element_size).Set(Vt.FloatArray(joint_weights))
    if joints is not None:
        binding.CreateJointsAttr(joints)
    return binding


def chain_weights(points: np.ndarray, joint_count: int, element_size: int, rng) -> tuple[list, list]:
    """Each point's ``element_size`` nearest joints (by height), weighted by closeness, normalized."""
    heights = points[:, 1]
    indices, weights = [], []
    for y in heights:
        distance = np.abs(np.arange(joint_count) - y)
        order = np.argsort(distance)[:element_size]
        w = 1.0 / (distance[order] + 0.3) + rng.uniform(0, 0.1, size=len(order))
        indices += [int(i) for i in order]
        weights += [float(v) for v in w / w.sum()]
    return indices, weights


def features_scene(path, *, fps: float = 30.0, method: str = "classicLinear", rigid_anim: bool = True, seed: int = 1):
    """One stage with: an animated, transformed skeleton; a mesh of element size 3 with its own transform,
    a geomBindTransform and a ``skel:joints`` order of its own (a subset, reordered); the skeleton bound
    on the SkelRoot (inherited); a rigid (constant) mesh and a rigid Sphere; animation samples between
    whole frames; ``timeCodesPerSecond`` = ``fps``."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(6)
    world = UsdGeom.Xform.Define(stage, "/World")
    world.AddTranslateOp().Set(Gf.Vec3d(2.0, 0.0, -1.0))
    root = UsdSkel.Root.Define(stage, "/World/Character")
    UsdGeom.Xformable(root).AddRotateYOp().Set(30.0)
    skel = skeleton(stage, "/World/Character/Skel")
    skel_xform = UsdGeom.Xformable(skel)
    op = skel_xform.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0.5, 0), 1)
    op.Set(Gf.Vec3d(0.3, 0.5, 0), 6)  # the skeleton itself moves
    anim = animation(stage, "/World/Character/Skel/Anim", JOINTS, [1, 2.5, 3.25, 4, 6], rigid=rigid_anim, seed=seed)
    root_binding = UsdSkel.BindingAPI.Apply(root.GetPrim())
    root_binding.CreateSkeletonRel().SetTargets([skel.GetPath()])  # inherited by the meshes below
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    body = grid_mesh(stage, "/World/Character/Body")
    UsdGeom.Xformable(body).AddTranslateOp().Set(Gf.Vec3d(0.2, -0.1, 0.0))  # the mesh's own transform
    points = np.asarray(body.GetPointsAttr().Get())
    own_joints = [JOINTS[2], JOINTS[0], JOINTS[1]]  # a subset of the skeleton's, in another order
    indices, weights = chain_weights(points, 3, 3, rng)
    remap = {0: 1, 1: 2, 2: 0}  # chain joint i (by height) -> its place in own_joints
    binding = bind(
        body.GetPrim(), joint_indices=[remap[i] for i in indices], joint_weights=weights, element_size=3,
        joints=own_joints,
    )  # fmt: skip
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d().SetTranslate(Gf.Vec3d(0.0, 0.05, 0.0)) * _rotation("y", 5))
    binding.CreateSkinningMethodAttr(method)

    plate = grid_mesh(stage, "/World/Character/Plate", rows=3, columns=3, height=0.5)
    bind(plate.GetPrim(), joint_indices=[1, 2], joint_weights=[0.7, 0.3], element_size=2, interpolation="constant")
    UsdSkel.BindingAPI(plate.GetPrim()).CreateSkinningMethodAttr(method)

    ball = UsdGeom.Sphere.Define(stage, "/World/Character/Ball")
    ball.CreateRadiusAttr(0.2)
    bind(ball.GetPrim(), joint_indices=[3], joint_weights=[1.0], element_size=1, interpolation="constant")
    stage.GetRootLayer().Save()
    return path


def blend_shape_scene(path, *, weights_per_time=None):
    """A skinned mesh with three blend shapes: sparse (``pointIndices``) with in-betweens at 0.5 and 1.5,
    dense with an in-between at -0.5, and one the animation does not drive; weights animated (negative
    ones included), ``weights_per_time``: time -> the weights of ["sparse", "dense"] (default: a ramp)."""
    rng = np.random.default_rng(5)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    UsdSkel.Root.Define(stage, "/Face")
    skel = skeleton(stage, "/Face/Skel", JOINTS[:2])
    times = [1, 2, 3, 4, 5]
    anim = animation(stage, "/Face/Skel/Anim", JOINTS[:2], times, seed=7)
    anim.CreateBlendShapesAttr(["sparse", "dense"])
    attr = anim.CreateBlendShapeWeightsAttr()
    table = weights_per_time or {
        t: [(-0.7, 1.8), (0.25, -0.9), (0.8, 0.3), (1.4, -0.2), (2.2, 1.1)][t - 1] for t in times
    }
    for time, values in table.items():
        attr.Set(Vt.FloatArray(list(values)), time)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = grid_mesh(stage, "/Face/Mesh", rows=6, columns=4, height=1.5)
    points = np.asarray(mesh.GetPointsAttr().Get())
    indices, weights = chain_weights(points, 2, 2, rng)
    binding = bind(mesh.GetPrim(), joint_indices=indices, joint_weights=weights, element_size=2)
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    n = len(points)
    sparse_points = rng.choice(n, size=n // 2, replace=False)
    shapes = {}
    for name in ("sparse", "dense", "idle"):
        shape = UsdSkel.BlendShape.Define(stage, f"/Face/Mesh/{name}")
        count = len(sparse_points) if name == "sparse" else n
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(rng.normal(scale=0.2, size=(count, 3)).astype(np.float32)))
        if name == "sparse":
            shape.CreatePointIndicesAttr(Vt.IntArray([int(i) for i in sparse_points]))
            for weight in (0.5, 1.5):
                inbetween = shape.CreateInbetween(f"at{str(weight).replace('.', '_')}")
                inbetween.SetWeight(weight)
                inbetween.SetOffsets(Vt.Vec3fArray.FromNumpy(rng.normal(scale=0.2, size=(count, 3)).astype(np.float32)))
        if name == "dense":
            inbetween = shape.CreateInbetween("below")
            inbetween.SetWeight(-0.5)
            inbetween.SetOffsets(Vt.Vec3fArray.FromNumpy(rng.normal(scale=0.2, size=(count, 3)).astype(np.float32)))
        shapes[name] = shape
    binding.CreateBlendShapesAttr(["idle", "dense", "sparse"])  # the mesh's own order, one undriven
    binding.CreateBlendShapeTargetsRel().SetTargets([shapes[name].GetPath() for name in ("idle", "dense", "sparse")])
    stage.GetRootLayer().Save()
    return path


def several_roots_scene(path):
    """Two SkelRoots, each with its own skeleton, animation and mesh."""
    rng = np.random.default_rng(2)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(4)
    for n, name in enumerate(("Left", "Right")):
        root = UsdSkel.Root.Define(stage, f"/{name}")
        UsdGeom.Xformable(root).AddTranslateOp().Set(Gf.Vec3d(3.0 * n, 0, 0))
        skel = skeleton(stage, f"/{name}/Skel", JOINTS[:3])
        anim = animation(stage, f"/{name}/Skel/Anim", JOINTS[:3], [1, 2, 3, 4], seed=n)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        mesh = grid_mesh(stage, f"/{name}/Mesh", rows=8, columns=3, height=2.0)
        indices, weights = chain_weights(np.asarray(mesh.GetPointsAttr().Get()), 3, 2, rng)
        bind(
            mesh.GetPrim(), joint_indices=indices, joint_weights=weights, element_size=2
        ).CreateSkeletonRel().SetTargets([skel.GetPath()])
    stage.GetRootLayer().Save()
    return path


def package_usdz(source, target) -> None:
    """``source`` packaged as a .usdz (usd-core's own packager)."""
    from pxr import UsdUtils

    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(source)), str(target))


def instanced_scene(path, character, *, instanceable: bool = True):
    """Two instances of ``character``'s ``/Left`` SkelRoot (several_roots_scene), each under its own
    translated Xform; ``instanceable=False`` gives the same scene without instancing."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(4)
    for i in range(2):
        outer = UsdGeom.Xform.Define(stage, f"/Crowd/P{i}")
        outer.AddTranslateOp().Set(Gf.Vec3d(5.0 * i, 0, 0))
        prim = stage.DefinePrim(f"/Crowd/P{i}/C")  # typeless: the reference makes it a SkelRoot
        prim.GetReferences().AddReference(str(character), "/Left")
        prim.SetInstanceable(instanceable)
    stage.GetRootLayer().Save()
    return path
