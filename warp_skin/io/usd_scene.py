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

from ..errors import FileFormatError, ShapeError, UsageError, WarpSkinError, require
from ..model.capture import Capture, check_affine
from ..model.shapes import BlendShapes
from .mesh import Mesh
from .usd_diagnostics import UsdDiagnostics, missing_assets, usd_message

__all__ = ["MAX_STAGE_FRAMES", "UsdScene", "UsdSkin", "load_usd"]

MAX_STAGE_FRAMES = 100_000
"""The most frames a stage's own range gives (:meth:`UsdScene.frames`); a longer range needs its frames
named (``frames=``, on the command line ``--frames``)."""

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

    def __init__(self, path, stage, skins: list[UsdSkin], skeleton_count: int, diagnostics: UsdDiagnostics):
        self.path = Path(path)
        self.stage = stage
        self.skins = skins
        self.skeleton_count = skeleton_count
        self.start = float(stage.GetStartTimeCode())
        self.end = float(stage.GetEndTimeCode())
        self.fps = float(stage.GetTimeCodesPerSecond())
        self.diagnostics = diagnostics  # usd-core prints nothing while the scene lives
        self.notices: list[str] = []
        """What was read leniently, as BakeSkinning reads it (one line each, naming the attribute and time)."""
        from pxr import UsdGeom

        self._xform_cache = UsdGeom.XformCache()

    def _notice(self, line: str) -> None:
        if line not in self.notices:
            self.notices.append(line)

    def frames(self) -> list[float]:
        """The stage's frames as time codes: ``startTimeCode`` + k . (timeCodesPerSecond /
        framesPerSecond) up to ``endTimeCode`` (whole time codes when the two rates agree)."""
        frames_per_second = float(self.stage.GetFramesPerSecond()) or self.fps
        step = self.fps / frames_per_second if frames_per_second > 0 else 1.0
        # Frames at or before endTimeCode exactly: one just short of a frame (3023.99999999994, as DCCs
        # write 3024) ends on the frame before it; the division's rounding is settled by the product.
        count = int(np.floor((self.end - self.start) / step)) + 1
        if self.start + count * step <= self.end:
            count += 1
        while count > 1 and self.start + (count - 1) * step > self.end:
            count -= 1
        if count > MAX_STAGE_FRAMES:
            raise UsageError(
                f"frames: {self.path}'s range {self.start:.15g}-{self.end:.15g} is {count} frames, more than "
                f"{MAX_STAGE_FRAMES}: name the frames to read"
            )
        return [self.start + k * step for k in range(max(count, 1))]

    def sample_times(self) -> list[float]:
        """Where a bake writes samples, as ``UsdSkel.BakeSkinning`` does: every frame (:meth:`frames`)
        and every time the skeletons' animations are sampled at within the stage's range, so that a
        reader between two frames interpolates the same samples UsdSkel would. None is outside the
        stage's [startTimeCode, endTimeCode] (BakeSkinning's default interval bakes every sample of the
        animation, outside the range too; a reader of the stage's range sees the same frames)."""
        times = set(self.frames())
        for skin in self.skins:
            anim = skin._skeleton.GetAnimQuery()
            if anim:
                times.update(anim.GetJointTransformTimeSamples())
                times.update(anim.GetBlendShapeWeightTimeSamples())
        return sorted(float(t) for t in times if self.start <= t <= self.end)

    def is_static(self, skin: UsdSkin) -> bool:
        """Whether nothing that poses ``skin`` can vary in time: no joint or blend shape weight samples, no
        animated transform on the skeleton, the prim or their ancestors, no point samples. BakeSkinning
        writes such a prim's skinned points as the default value alone."""
        from pxr import UsdGeom

        anim = skin._skeleton.GetAnimQuery()  # blend shape weights too, for a prim of blend shapes alone
        if anim and (anim.JointTransformsMightBeTimeVarying() or anim.BlendShapeWeightsMightBeTimeVarying()):
            return False
        prim = self.stage.GetPrimAtPath(skin.path)
        if prim.IsA(UsdGeom.PointBased) and UsdGeom.PointBased(prim).GetPointsAttr().ValueMightBeTimeVarying():
            return False
        for start in (self.skeleton_prim(skin) if skin.skinned else prim, prim):
            while start and not start.IsPseudoRoot():
                xformable = UsdGeom.Xformable(start)
                if xformable and xformable.TransformMightBeTimeVarying():
                    return False
                start = start.GetParent()
        return True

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
            # As BakeSkinning (measured): the sample's weights go to the blendShapes in order as far as
            # both reach; extra weights are dropped, shapes past the weights get 0. (Between two samples
            # of different sizes usd-core holds the earlier sample.)
            self._notice(
                f"{self.path}: {anim.GetPrim().GetPath()}.blendShapeWeights: {len(values)} weights at time "
                f"{time:g} for {len(order)} blendShapes: the first {min(len(values), len(order))} applied in "
                "order, as UsdSkel.BakeSkinning does"
            )
            values = np.concatenate([values, np.zeros(len(order))])[: len(order)]
        if not np.all(np.isfinite(values)):
            raise ShapeError(f"{self.path}: {anim.GetPrim().GetPath()}.blendShapeWeights: non-finite at time {time:g}")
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
    from pxr import Usd

    path = Path(path)
    if path.suffix.lower() not in USD_SCENE_SUFFIXES:
        raise UsageError(f"{path}: USD scenes are {', '.join(USD_SCENE_SUFFIXES)}")
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not a USD file")
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    diagnostics = UsdDiagnostics()
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as error:  # usd-core raises Tf errors of its own kind
        raise FileFormatError(f"{path}: not a USD stage usd-core can open: {usd_message(error)}") from None
    if stage is None:
        raise FileFormatError(f"{path}: not a USD stage usd-core can open")
    missing = missing_assets(diagnostics.messages())
    if missing:
        raise FileFormatError(
            f"{path}: cannot open {', '.join(missing)} (a sublayer, reference or payload of the stage)"
        )
    _check_rates(path, stage)
    seen = len(diagnostics.messages())
    try:
        skins, skeletons = _skins(path, stage, faces)
    except WarpSkinError as error:
        said = diagnostics.since(seen)
        raise type(error)(f"{error} (usd-core: {'; '.join(said)})" if said else str(error)) from None
    if not skins:
        raise FileFormatError(f"{path}: no skinned prim (no SkelRoot binds a skeleton to a mesh)")
    scene = UsdScene(path, stage, skins, len(skeletons), diagnostics)
    for line in diagnostics.since(seen):
        scene._notice(f"{path}: usd-core: {line}")
    return scene


def _check_rates(path: Path, stage) -> None:
    for name in ("timeCodesPerSecond", "framesPerSecond"):
        value = float(stage.GetMetadata(name)) if stage.HasAuthoredMetadata(name) else 24.0
        if not np.isfinite(value) or value <= 0:
            raise FileFormatError(f"{path}: {name} = {value:g} (needs a positive rate)")


def _skins(path: Path, stage, faces: bool) -> tuple[list, set]:
    """Every skinning target under every SkelRoot, and the skeletons' paths; bindings whose
    ``skel:skeleton`` names no Skeleton are refused."""
    from pxr import Usd, UsdGeom, UsdSkel

    cache = UsdSkel.Cache()
    skins, skeletons = [], set()
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        binding_api = UsdSkel.BindingAPI(prim)
        relationship = binding_api.GetSkeletonRel() if prim.HasAPI(UsdSkel.BindingAPI) else None
        for target in relationship.GetForwardedTargets() if relationship else []:
            if not UsdSkel.Skeleton(stage.GetPrimAtPath(target)):
                raise FileFormatError(
                    f"{path}: {prim.GetPath()}.skel:skeleton: {target} is not a Skeleton (no such prim)"
                )
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, Usd.TraverseInstanceProxies())
        for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
            skeleton = cache.GetSkelQuery(binding.GetSkeleton())
            if not skeleton:
                continue
            name = str(binding.GetSkeleton().GetPrim().GetPath())
            if name not in skeletons:
                _check_skeleton(path, binding.GetSkeleton(), skeleton)
            skeletons.add(name)
            for query in binding.GetSkinningTargets():
                skins.append(_skin(path, stage, query, skeleton, UsdGeom, faces))
    return skins, skeletons


def _check_skeleton(path: Path, skel, query) -> None:
    """Refuse what UsdSkel cannot pose right: empty or repeated joint names, bind or rest transforms of
    another count than the joints or not finite and affine, non-finite animation samples."""
    from pxr import UsdSkel

    where = f"{path}: {skel.GetPrim().GetPath()}"
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    for i, joint in enumerate(joints):
        if not joint:
            raise FileFormatError(f"{where}.joints: joint {i} has an empty name")
    repeated = sorted({j for j in joints if joints.count(j) > 1})
    if repeated:
        raise FileFormatError(f"{where}.joints: {repeated[0]!r} is named more than once")
    for name in ("bindTransforms", "restTransforms"):
        attribute = skel.GetPrim().GetAttribute(name)
        if not attribute or not attribute.HasAuthoredValue():
            continue
        values = _matrices(attribute.Get()) if attribute.Get() is not None else np.zeros((0, 4, 4))
        if len(values) != len(joints):
            raise FileFormatError(f"{where}.{name}: {len(values)} transforms for {len(joints)} joints")
        if not np.all(np.isfinite(values)):
            bad = int(np.nonzero(~np.isfinite(values).all(axis=(1, 2)))[0][0])
            raise FileFormatError(f"{where}.{name}: transform {bad} ({joints[bad]!r}) is not finite")
        check_affine(values, lambda i, n=name: f"{where}.{n}: transform {i} ({joints[i]!r})", error=FileFormatError)
    anim = query.GetAnimQuery()
    if not anim:
        return
    animation = UsdSkel.Animation(anim.GetPrim())
    for attribute in (animation.GetTranslationsAttr(), animation.GetRotationsAttr(), animation.GetScalesAttr()):
        if not attribute:
            continue
        for time in [None, *attribute.GetTimeSamples()]:
            value = attribute.Get() if time is None else attribute.Get(time)
            if value is None:
                continue
            array = np.asarray(value, dtype=np.float64)  # a quaternion array reads (i, j, k, real)
            if not np.all(np.isfinite(array)):
                at = "its default" if time is None else f"time {time:g}"
                raise FileFormatError(f"{path}: {anim.GetPrim().GetPath()}.{attribute.GetName()}: not finite at {at}")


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
    _check_element_size(where, prim)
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
    unused = weights == 0.0
    if unused.any():
        indices = np.where(unused, -1, indices)
        order = np.argsort(indices < 0, axis=1, kind="stable")
        indices = np.take_along_axis(indices, order, axis=1)
        weights = np.where(indices >= 0, np.take_along_axis(weights, order, axis=1), 0.0)
    indices = indices.astype(np.int32)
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


def _check_element_size(where: str, prim) -> None:
    """Refuse authored influences whose elementSize is below 1 or does not divide the arrays, or that
    differ between indices and weights (UsdSkel skips such a prim, or reads it as not skinned)."""
    from pxr import UsdSkel

    binding = UsdSkel.BindingAPI(prim)
    primvars = [binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()]
    if not all(primvar and primvar.GetAttr().HasAuthoredValue() for primvar in primvars):
        return
    sizes = []
    for primvar in primvars:
        attribute = primvar.GetAttr()
        size = attribute.GetMetadata("elementSize")
        size, values = (1 if size is None else int(size)), attribute.Get()
        name = attribute.GetName()
        if size < 1:
            raise FileFormatError(f"{where}.{name}: elementSize {size} (needs 1 or more)")
        count = 0 if values is None else len(values)
        if count % size:
            raise FileFormatError(f"{where}.{name}: {count} values, not a multiple of elementSize {size}")
        sizes.append((name, size, count))
    if sizes[0][1:] != sizes[1][1:]:
        (a, size_a, count_a), (b, size_b, count_b) = sizes
        raise FileFormatError(
            f"{where}: {a} has {count_a} values of elementSize {size_a}, {b} {count_b} of elementSize {size_b}"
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
