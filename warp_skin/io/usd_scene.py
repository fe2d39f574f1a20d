"""UsdSkel scenes in (the optional ``usd`` extra, usd-core): every skinned prim of a stage, read through
usd-core's own queries, as captures and per-time joint transforms the device layer deforms.

What is computed per joint comes from usd-core: ``UsdSkel.Cache`` finds the SkelRoots and their
bindings (instance proxies included), ``SkinningQuery`` gives each prim's influences (any element size,
vertex or constant interpolation), its ``skel:joints`` order, ``geomBindTransform`` and
``skinningMethod`` (inherited binding properties resolved), ``SkeletonQuery.ComputeSkinningTransforms``
the joints' skinning transforms at any time (animation samples between frames interpolated as UsdSkel
does), the anim query the blend shape weights, and ``ComputeSkinnedTransform`` a rigid gprim's transform.
What is per point (the skinned points and normals) is the kernels'.

A skinned point-based prim's result is in skeleton space; written into the prim's own space it is
``p_skel . S(t) . M(t)^-1`` (row vectors), S the skeleton's local-to-world and M the prim's: the
:meth:`UsdScene.to_prim` transform. A rigidly bound prim (a Sphere, a Cube, a mesh of constant
influences without blend shapes) gets a new local transform per time instead, as BakeSkinning gives it.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, ShapeError, UsageError, require
from ..model.capture import Capture
from ..model.shapes import BlendShapes
from .mesh import Mesh

__all__ = ["UsdScene", "UsdSkin", "load_usd"]

USD_SCENE_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")

_METHODS = {"classicLinear": "linear", "dualQuaternion": "dual_quaternion"}


def _matrices(values) -> np.ndarray:
    """A Vt/Gf matrix array as shape [n, 4, 4] float64 (row vectors, as Gf keeps them)."""
    return np.asarray(values, dtype=np.float64).reshape(-1, 4, 4)


@dataclass(eq=False)
class UsdSkin:
    """One skinned prim of a stage.

    Attributes:
        path: the prim's path (``/Root/Mesh``).
        kind: ``"points"`` for a point-based prim (Mesh, BasisCurves, Points), whose points are skinned;
            ``"xform"`` for a rigidly bound prim (a Sphere, a Cube, or a mesh of constant influences and
            no blend shapes), whose transform is, as BakeSkinning bakes them.
        mesh: the rest points in the prim's space, before ``geom_bind`` ([point_count, 3]), with the
            mesh's triangles (none for curves) and its normals (``normal_points``: the point of each, for
            faceVarying ones); None for ``"xform"``.
        capture: the influences as a Capture, one region per joint of the prim's ``skel:joints`` order
            (or the skeleton's), ``rest_inverse`` the identity: the skinning transforms already hold the
            inverse bind transforms.
        geom_bind: shape [4, 4], the prim's ``geomBindTransform``.
        method: ``"linear"`` or ``"dual_quaternion"`` (``skinningMethod``).
        rigid: the influences are constant (one set for the whole prim).
        skinned: the prim has joint influences; False for blend shapes alone (its points stay in its space).
        shapes: the prim's blend shapes (offsets in the prim's space), or None.
        normals_interpolation: ``"vertex"``, ``"varying"``, ``"faceVarying"`` or None.
    """

    path: str
    kind: str
    mesh: Mesh | None
    capture: Capture
    geom_bind: np.ndarray
    method: str
    rigid: bool
    skinned: bool = True
    shapes: BlendShapes | None = None
    normals_interpolation: str | None = None
    _query: object = field(default=None, repr=False)
    _skeleton: object = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]


class UsdScene:
    """A stage's skinned prims and their poses at any time code (see the module docstring)."""

    def __init__(self, path, stage, skins: list[UsdSkin], skeleton_count: int):
        self.path = Path(path)
        self.stage = stage
        self.skins = skins
        self.skeleton_count = skeleton_count
        self.start = float(stage.GetStartTimeCode())
        self.end = float(stage.GetEndTimeCode())
        self.fps = float(stage.GetTimeCodesPerSecond())
        from pxr import UsdGeom

        self._xform_cache = UsdGeom.XformCache()

    def frames(self) -> list[float]:
        """The stage's frames as time codes: ``startTimeCode`` + k . (timeCodesPerSecond /
        framesPerSecond) up to ``endTimeCode`` (whole time codes when the two rates agree)."""
        frames_per_second = float(self.stage.GetFramesPerSecond()) or self.fps
        step = self.fps / frames_per_second if frames_per_second > 0 else 1.0
        count = int(np.floor((self.end - self.start) / step + 1e-9)) + 1
        return [self.start + k * step for k in range(max(count, 1))]

    def sample_times(self) -> list[float]:
        """Where a bake writes samples, as ``UsdSkel.BakeSkinning`` does: every frame (:meth:`frames`)
        and every time the skeletons' animations are sampled at within the stage's range, so that a
        reader between two frames interpolates the same samples UsdSkel would."""
        times = set(self.frames())
        for skin in self.skins:
            anim = skin._skeleton.GetAnimQuery()
            if anim:
                times.update(anim.GetJointTransformTimeSamples())
                times.update(anim.GetBlendShapeWeightTimeSamples())
        return sorted(float(t) for t in times if self.start - 1e-9 <= t <= self.end + 1e-9)

    def skinning_xforms(self, skin: UsdSkin, time: float) -> np.ndarray:
        """shape [region_count, 4, 4]: the joints' skinning transforms at ``time``, in the prim's joint order."""
        if not skin.skinned:
            return np.tile(np.eye(4), (skin.capture.region_count, 1, 1))
        xforms = skin._skeleton.ComputeSkinningTransforms(time)
        if xforms is None or len(xforms) == 0 and skin.capture.region_count:
            raise FileFormatError(f"{self.path}: {skin.path}: its skeleton gives no skinning transforms at {time:g}")
        mapper = skin._query.GetJointMapper()
        if mapper is not None and not mapper.IsIdentity():
            from pxr import Vt

            # The prim's skel:joints order; a joint the skeleton lacks keeps the identity, as UsdSkel does.
            identities = Vt.Matrix4dArray.FromNumpy(np.tile(np.eye(4), (skin.capture.region_count, 1, 1)))
            xforms = mapper.RemapTransforms(xforms, identities)
        return _matrices(xforms)

    def skeleton_prim(self, skin: UsdSkin):
        """The skin's skeleton prim as the stage places it: under an instance, the instance proxy (the
        skeleton query names the prototype's, which has no place in the scene)."""
        skeleton = skin._skeleton.GetPrim()
        if not skeleton.IsInPrototype():
            return skeleton
        prim = self.stage.GetPrimAtPath(skin.path)
        while prim and not prim.IsInstance():
            prim = prim.GetParent()
        if not prim:
            return skeleton
        prototype = prim.GetPrototype().GetPath()
        return self.stage.GetPrimAtPath(skeleton.GetPath().ReplacePrefix(prototype, prim.GetPath()))

    def _world(self, prim, time: float, *, parent: bool = False) -> np.ndarray:
        """shape [4, 4]: a prim's local-to-world (or its parent's) at ``time``."""
        from pxr import Usd

        self._xform_cache.SetTime(Usd.TimeCode(time))
        cache = self._xform_cache
        return _matrices(cache.GetParentToWorldTransform(prim) if parent else cache.GetLocalToWorldTransform(prim))[0]

    def to_world(self, skin: UsdSkin, time: float) -> np.ndarray:
        """shape [4, 4]: skeleton space to world space at ``time`` (the skeleton's local-to-world; the
        prim's own for a prim without joint influences)."""
        prim = self.skeleton_prim(skin) if skin.skinned else self.stage.GetPrimAtPath(skin.path)
        return self._world(prim, time)

    def to_prim(self, skin: UsdSkin, time: float) -> np.ndarray:
        """shape [4, 4]: skeleton space to the prim's own space at ``time`` (``S . M^-1``, row vectors);
        the identity for a prim without joint influences."""
        if not skin.skinned:
            return np.eye(4)
        return self.to_world(skin, time) @ np.linalg.inv(self._world(self.stage.GetPrimAtPath(skin.path), time))

    def shape_weights(self, skin: UsdSkin, time: float) -> np.ndarray | None:
        """shape [shape_count]: the prim's blend shape weights at ``time`` in its ``skel:blendShapes``
        order (0 for a shape the animation does not drive); None without blend shapes."""
        if skin.shapes is None:
            return None
        anim = skin._skeleton.GetAnimQuery()
        if not anim:
            return np.zeros(skin.shapes.shape_count)
        values = np.asarray(anim.ComputeBlendShapeWeights(time), dtype=np.float64)
        order = list(anim.GetBlendShapeOrder())
        if len(values) != len(order):
            raise ShapeError(
                f"{self.path}: {anim.GetPrim().GetPath()}.blendShapeWeights: {len(values)} weights at time "
                f"{time:g} for {len(order)} blendShapes"
            )
        weights = dict(zip(order, values, strict=True))
        return np.array([weights.get(name, 0.0) for name in skin.shapes.names])

    def rigid_xform(self, skin: UsdSkin, time: float) -> np.ndarray:
        """shape [4, 4]: a rigid ``"xform"`` prim's new local transform at ``time``: UsdSkel's skinned
        transform (skeleton space), then into the prim's parent's space."""
        from pxr import Usd, Vt

        xforms = Vt.Matrix4dArray.FromNumpy(self.skinning_xforms(skin, time))
        skinned = _matrices(skin._query.ComputeSkinnedTransform(xforms, Usd.TimeCode(time)))[0]
        parent_world = self._world(self.stage.GetPrimAtPath(skin.path), time, parent=True)
        return skinned @ self.to_world(skin, time) @ np.linalg.inv(parent_world)


def load_usd(path, *, faces: bool = True) -> UsdScene:
    """Read a UsdSkel stage (``.usd``, ``.usda``, ``.usdc``, ``.usdz``): every skinned prim under every
    SkelRoot, instances included, in traversal order. ``faces=False`` leaves the meshes' triangles out
    (a bake writes points only).

    Raises:
        MissingPackageError: usd-core is not installed (the ``usd`` extra).
        FileFormatError: not a USD file, no skinned prim, or a prim whose skinning data UsdSkel refuses.
    """
    require("pxr", "usd", "USD scenes")
    from pxr import Usd, UsdGeom, UsdSkel

    path = Path(path)
    if path.suffix.lower() not in USD_SCENE_SUFFIXES:
        raise UsageError(f"{path}: USD scenes are {', '.join(USD_SCENE_SUFFIXES)}")
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as error:  # usd-core raises Tf errors of its own kind
        raise FileFormatError(f"{path}: not a USD stage usd-core can open: {str(error).strip()[:200]}") from None
    if stage is None:
        raise FileFormatError(f"{path}: not a USD stage usd-core can open")
    cache = UsdSkel.Cache()
    skins, skeletons = [], set()
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, Usd.TraverseInstanceProxies())
        for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
            skeleton = cache.GetSkelQuery(binding.GetSkeleton())
            if not skeleton:
                continue
            skeletons.add(str(binding.GetSkeleton().GetPrim().GetPath()))
            for query in binding.GetSkinningTargets():
                skins.append(_skin(path, stage, query, skeleton, UsdGeom, faces))
    if not skins:
        raise FileFormatError(f"{path}: no skinned prim (no SkelRoot binds a skeleton to a mesh)")
    return UsdScene(path, stage, skins, len(skeletons))


def _skin(path: Path, stage, query, skeleton, UsdGeom, with_faces: bool = True) -> UsdSkin:
    """One skinning target as a UsdSkin."""
    from pxr import Usd

    prim = query.GetPrim()
    where = f"{path}: {prim.GetPath()}"
    joints = list(query.GetJointOrder() or skeleton.GetJointOrder())
    point_based = prim.IsA(UsdGeom.PointBased)
    points = None
    if point_based:
        points = np.asarray(UsdGeom.PointBased(prim).GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise FileFormatError(f"{where}.points: no rest points")
    count = len(points) if points is not None else 1
    has_joints = bool(query.HasJointInfluences())
    if has_joints:
        influences = query.ComputeVaryingJointInfluences(count, Usd.TimeCode.Default())
        if influences is None:
            raise FileFormatError(f"{where}: jointIndices/jointWeights that UsdSkel cannot read for {count} points")
        indices, weights = (np.asarray(a) for a in influences)
        k = max(1, int(query.GetNumInfluencesPerComponent()))
    else:  # blend shapes alone: the points stay in the prim's space
        indices, weights, k = np.full(count, -1), np.zeros(count), 1
    if indices.size != count * k or weights.size != count * k:
        raise FileFormatError(f"{where}: {indices.size} joint influences for {count} points of {k} each")
    indices = indices.reshape(count, k).astype(np.int64)
    weights = weights.reshape(count, k).astype(np.float64)
    if has_joints and indices.size and (indices.min() < 0 or indices.max() >= len(joints)):
        bad = indices[(indices < 0) | (indices >= len(joints))][0]
        raise FileFormatError(f"{where}.primvars:skel:jointIndices: joint {bad} of {len(joints)}")
    # A zero weight is no influence; the used pairs go first, as a Capture keeps them.
    indices = np.where(weights != 0.0, indices, -1)
    order = np.argsort(indices < 0, axis=1, kind="stable")
    indices = np.take_along_axis(indices, order, axis=1).astype(np.int32)
    weights = np.where(indices >= 0, np.take_along_axis(weights, order, axis=1), 0.0)
    capture = Capture(
        indices=indices,
        weights=weights,
        paths=[str(j) for j in joints] or ["(no joint)"],
        rest_inverse=np.tile(np.eye(4), (max(len(joints), 1), 1, 1)),
        region_shapes=np.ones((max(len(joints), 1), 4)),
    )
    method = _METHODS.get(str(query.GetSkinningMethod()))
    if method is None:
        raise FileFormatError(f"{where}.primvars:skel:skinningMethod: {query.GetSkinningMethod()!r} is not supported")
    mesh = None
    interpolation = None
    if point_based:
        faces = np.zeros((0, 3), dtype=np.int64)
        normals = normal_points = None
        if prim.IsA(UsdGeom.Mesh):
            geometry = UsdGeom.Mesh(prim)
            counts = np.asarray(geometry.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
            corners = np.asarray(geometry.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
            if with_faces:
                faces = _fan(counts, corners)
            authored = geometry.GetNormalsAttr()
            if authored.HasAuthoredValue():
                normals = np.asarray(authored.Get(Usd.TimeCode.Default()), dtype=np.float64).reshape(-1, 3)
                interpolation = str(geometry.GetNormalsInterpolation())
                if interpolation == "faceVarying":
                    normal_points = corners
                elif interpolation in ("vertex", "varying"):
                    normal_points = np.arange(len(points))
                else:
                    normals = interpolation = None  # uniform/constant normals: not moved per point
                if normals is not None and len(normals) != len(normal_points):
                    raise FileFormatError(
                        f"{where}.normals: {len(normals)} for {len(normal_points)} {interpolation} items"
                    )
        mesh = Mesh(points=points, faces=faces, normals=normals, normal_points=normal_points, source=path)
    shapes = _blend_shapes(where, stage, query, len(points)) if point_based and query.HasBlendShapes() else None
    rigid = bool(query.IsRigidlyDeformed())
    # As BakeSkinning: a rigidly bound prim moves by its transform, unless blend shapes move its points.
    kind = "points" if point_based and (not rigid or shapes is not None or not has_joints) else "xform"
    return UsdSkin(
        path=str(prim.GetPath()),
        kind=kind,
        mesh=mesh,
        capture=capture,
        geom_bind=_matrices(query.GetGeomBindTransform(Usd.TimeCode.Default()))[0],
        method=method,
        rigid=rigid,
        skinned=has_joints,
        shapes=shapes,
        normals_interpolation=interpolation,
        _query=query,
        _skeleton=skeleton,
    )


def _fan(counts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Polygons (face vertex counts and indices) fan-triangulated: shape [triangle_count, 3] (no loop:
    a polygon of c corners starting at s gives (s, s + j, s + j + 1) for j = 1 .. c - 2)."""
    triangles_per_face = np.maximum(counts - 2, 0)
    total = int(triangles_per_face.sum())
    if total == 0 or corners.size < counts.sum():
        return np.zeros((0, 3), dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    first = np.repeat(starts, triangles_per_face)
    before = np.concatenate([[0], np.cumsum(triangles_per_face)[:-1]])
    j = np.arange(total) - np.repeat(before, triangles_per_face) + 1
    return np.stack([corners[first], corners[first + j], corners[first + j + 1]], axis=1).astype(np.int64)


def _blend_shapes(where: str, stage, query, point_count: int) -> BlendShapes | None:
    """The prim's ``skel:blendShapes`` / ``skel:blendShapeTargets`` as BlendShapes (in-betweens and
    ``pointIndices`` kept)."""
    from pxr import UsdSkel

    names = list(query.GetBlendShapeOrder() or [])
    targets = query.GetBlendShapeTargetsRel().GetTargets() if query.GetBlendShapeTargetsRel() else []
    if len(names) != len(targets):
        raise ShapeError(f"{where}: {len(names)} skel:blendShapes for {len(targets)} skel:blendShapeTargets")
    pairs = []
    for name, target in zip(names, targets, strict=True):
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        if not shape:
            raise ShapeError(f"{where}: skel:blendShapeTargets: {target} is not a BlendShape")
        spec = {"offsets": np.asarray(shape.GetOffsetsAttr().Get(), dtype=np.float64).reshape(-1, 3)}
        indices = shape.GetPointIndicesAttr().Get()
        if indices is not None and len(indices):
            spec["indices"] = np.asarray(indices, dtype=np.int64)
        normal_offsets = shape.GetNormalOffsetsAttr().Get()
        if normal_offsets is not None and len(normal_offsets):
            spec["normal_offsets"] = np.asarray(normal_offsets, dtype=np.float64).reshape(-1, 3)
        inbetweens = []
        for inbetween in shape.GetInbetweens():
            entry = {
                "weight": float(inbetween.GetWeight()),
                "offsets": np.asarray(inbetween.GetOffsets()).reshape(-1, 3),
            }
            if "indices" in spec:
                entry["indices"] = spec["indices"]
            inbetweens.append(entry)
        if inbetweens:
            spec["inbetweens"] = inbetweens
        pairs.append((str(name), spec))
    return BlendShapes.from_offsets(point_count, pairs, where=f"{where}: blend shapes")
