"""UsdSkel baked to point caches, a drop-in for ``UsdSkel.BakeSkinning``: the same stage, flattened, with
every skinned prim's ``points`` (and ``normals`` where it has them, and ``extent``) time-sampled at each
frame in the prim's own space, rigid gprims' transforms baked, and the skinning bindings taken off, as
BakeSkinning leaves them (SkelRoots become Xforms, skinned prims bind no skeleton). Instanced SkelRoots
are baked too (BakeSkinning skips them): each instance that holds a skinned prim is made an ordinary
prim in the output, so that its prims can hold their own samples.

Per joint everything comes from usd-core (:mod:`warp_skin.io.usd_scene`); per point, the Deformer's kernels.
For linear blending the skeleton-to-prim transform ``S . M^-1`` is folded into the joints' transforms
(one matrix product a joint); for dual quaternions it is applied to the skinned points after, so that
the blend stays UsdSkel's.

With ``clip_writers``, the animated point prims' samples go to value-clip layers that worker processes
write (:mod:`.clips`); this module computes each frame into the chunk they are handed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...atomic import atomic_path, make_folders
from ...errors import UsageError, require
from ...io.usd import vt_points
from ...io.usd_scene import USD_SCENE_SUFFIXES, UsdScene, UsdSkin, load_usd
from ...model.checks import whole_number
from ..animation import bound_mesh, bound_shapes
from .clips import MAX_CLIP_WRITERS, ClipWriters, clip_folder

__all__ = ["BakeReport", "bake_usd"]

_OUTPUT_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclass(frozen=True)
class BakeReport:
    """What a bake wrote: the output file, the frames, and the prims whose points or transforms it baked."""

    output: Path
    frames: tuple[float, ...]
    point_prims: tuple[str, ...]
    xform_prims: tuple[str, ...]
    notices: tuple[str, ...] = ()
    """What was read leniently, as BakeSkinning reads it (:attr:`~warp_skin.io.usd_scene.UsdScene.notices`)."""
    clips: Path | None = None
    """The folder of the value-clip layers holding the point samples (``clip_writers``), or None."""


class _SkinBaker:
    """One skinned prim's Deformer and its per-frame results (points, normals) in the prim's space."""

    def __init__(self, scene: UsdScene, skin: UsdSkin, device, threads):
        from ...device.deformer import Deformer

        self.scene, self.skin = scene, skin
        bound = bound_mesh(skin)  # geomBindTransform first, as UsdSkel applies it
        self.rest_normals, self.normal_points = bound.normals, bound.normal_points
        shapes = None if skin.shapes is None else bound_shapes(skin)
        self.deformer = Deformer(skin.capture, bound.points, device=device, threads=threads, shapes=shapes)

    def frame(self, time: float, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(points [point_count, 3], normals [normal_count, 3] or None) at ``time``, in the prim's space;
        the points written into ``out`` (float32 [point_count, 3]) when given."""
        skin, scene = self.skin, self.scene
        xforms = scene.skinning_xforms(skin, time)
        to_prim = scene.to_prim(skin, time)
        weights = scene.shape_weights(skin, time)
        options = {"shape_weights": weights} if weights is not None else {}
        linear = skin.method == "linear"
        if linear:
            xforms = xforms @ to_prim  # p . X_k . T for every k: the same sum
            points = self.deformer.deform(xforms, method=skin.method, out=out, **options)
        else:
            points = self.deformer.deform(xforms, method=skin.method, **options)
            points = points @ to_prim[:3, :3].astype(np.float32) + to_prim[3, :3].astype(np.float32)
            if out is not None:
                out[...] = points
                points = out
        normals = None
        if self.rest_normals is not None:
            with_offsets = options if skin.shapes is not None and skin.shapes.has_normal_offsets else {}
            if linear:
                # UsdSkel's linear normals: sum_k w_k n . (M_k^-1)^T, then unit length. As directions
                # blended by the joints' inverse transposes, that is the vector kernel's sum.
                inverse_transposes = np.zeros_like(xforms)
                inverse_transposes[:, :3, :3] = np.linalg.inv(xforms[:, :3, :3]).transpose(0, 2, 1)
                inverse_transposes[:, 3, 3] = 1.0
                moved = self.deformer.deform_vectors(
                    self.rest_normals,
                    inverse_transposes,
                    kind="vector",
                    vector_points=self.normal_points,
                    **with_offsets,
                )
            else:
                moved = self.deformer.deform_vectors(
                    self.rest_normals,
                    xforms,
                    kind="normal",
                    vector_points=self.normal_points,
                    method=skin.method,
                    **with_offsets,
                )
                moved = moved @ np.linalg.inv(to_prim[:3, :3]).T.astype(np.float32)
            lengths = np.linalg.norm(moved, axis=1, keepdims=True)
            normals = moved / np.where(lengths > 0, lengths, 1.0)
        return points, normals

    def close(self) -> None:
        self.deformer.close()


def bake_usd(
    source,
    output,
    *,
    frames=None,
    device=None,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    clip_writers: int = 0,
) -> BakeReport:
    """Bake a UsdSkel stage's skinning into a new USD file, as ``UsdSkel.BakeSkinning`` would.

    Args:
        source: a ``.usd``/``.usda``/``.usdc``/``.usdz`` stage.
        output: the baked file, ``.usd``, ``.usda`` or ``.usdc`` (written atomically).
        frames: time codes to bake; None: every frame of the stage's range and every time its
            animations are sampled at (:meth:`~warp_skin.io.usd_scene.UsdScene.sample_times`), as
            BakeSkinning bakes.
        device: Warp device for the kernels; threads: CPU chunks (see :class:`~warp_skin.Deformer`).
        progress: called with (frames done, frames in all) after each frame.
        clip_writers: 0 writes every sample into the output's layer, as BakeSkinning does. N > 0: the
            animated point prims' samples go to value-clip layers written by N worker processes, in
            ``<stem>.clips/`` beside the output (see :mod:`warp_skin.pipeline.bake.clips`); the output opens
            as the same stage, its defaults from a sublayer there. The frames are then baked in
            increasing order.

    Raises:
        MissingPackageError: usd-core is not installed.
        FileFormatError, ShapeError: what :func:`warp_skin.io.usd_scene.load_usd` and the blend shape
            weights refuse, naming the file and the prim or attribute. FileFormatError also: a clip
            chunk with no room in its folder, or a clip layer that cannot be written, named.
    """
    require("pxr", "usd", "USD baking")

    output = Path(output)
    if output.suffix.lower() not in _OUTPUT_SUFFIXES:
        raise UsageError(f"output: {output}: a baked stage is {', '.join(_OUTPUT_SUFFIXES)}")
    if Path(source).suffix.lower() not in USD_SCENE_SUFFIXES:
        raise UsageError(f"source: {source}: USD scenes are {', '.join(USD_SCENE_SUFFIXES)}")
    clip_writers = whole_number("clip_writers", clip_writers, 0, MAX_CLIP_WRITERS, error=UsageError)
    make_folders(output)
    with contextlib.ExitStack() as stack:
        # The writers start first, while this process has one thread (they are forked then).
        writers = stack.enter_context(ClipWriters(output, clip_writers)) if clip_writers else None
        return _bake(source, output, frames, device, threads, progress, writers)


def _bake(source, output: Path, frames, device, threads, progress, writers: ClipWriters | None) -> BakeReport:
    """:func:`bake_usd` past its checks, its clip writers (or None) started."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    scene = load_usd(source, faces=False)  # a bake writes points, never the topology
    times = [float(f) for f in (scene.sample_times() if frames is None else frames)]
    if not times:
        raise UsageError("frames: none to bake")
    if writers is not None:
        times = sorted(set(times))  # clips take consecutive ranges of time
    baked = Usd.Stage.Open(scene.stage.Flatten())
    _uninstance(baked, [skin.path for skin in scene.skins])
    points_skins = [s for s in scene.skins if s.kind == "points"]
    xform_skins = [s for s in scene.skins if s.kind == "xform"]
    bakers = [_SkinBaker(scene, skin, device, threads) for skin in points_skins]
    try:
        targets = []
        for skin in points_skins:
            prim = baked.GetPrimAtPath(skin.path)
            geometry = UsdGeom.PointBased(prim)
            normals_attr = geometry.GetNormalsAttr() if skin.mesh.normals is not None else None
            targets.append((geometry.GetPointsAttr(), normals_attr, geometry.GetExtentAttr()))
        for skin in xform_skins:
            xformable = UsdGeom.Xformable(baked.GetPrimAtPath(skin.path))
            xformable.ClearXformOpOrder()
            xformable.AddTransformOp()
        # As BakeSkinning: a prim nothing animates gets its skinned points (or transform) as the default
        # value alone, computed once; the others a sample at each time.
        static = {s.path for s in scene.skins if scene.is_static(s)} if frames is None else set()
        if static >= {s.path for s in scene.skins}:
            times = times[:1]
        clipped = [] if writers is None or len(times) < 2 else [b for b in bakers if b.skin.path not in static]
        if clipped:
            prims = [(b.skin.path, b.skin.mesh.point_count, _normal_count(b)) for b in clipped]
            writers.start(prims, len(times), pinned=clipped[0].deformer.device.is_cuda)
        for done, time in enumerate(times, 1):
            code = Usd.TimeCode(time)
            if clipped:
                _clip_frame(writers, clipped, time)
            live = [(b, t) for b, t in zip(bakers, targets, strict=True)
                    if (done == 1 or b.skin.path not in static) and b not in clipped]  # fmt: skip
            arrays = [vt_points(baker.skin.mesh.point_count) for baker, _ in live]
            results = [baker.frame(time, out=view) for (baker, _), (_, view) in zip(live, arrays, strict=True)]
            with Sdf.ChangeBlock():
                for (values, _), (_, normals), (baker, (points_attr, normals_attr, extent_attr)) in zip(
                    arrays, results, live, strict=True
                ):
                    at = Usd.TimeCode.Default() if baker.skin.path in static else code
                    points_attr.Set(values, at)
                    if normals_attr is not None and normals is not None:
                        normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32)), at)
                    # usd-core's own extent, one pass in C++ (faster than numpy's min over axis 0 of [N, 3]).
                    extent_attr.Set(UsdGeom.PointBased.ComputeExtent(values), at)
                for skin in xform_skins:
                    if done > 1 and skin.path in static:
                        continue
                    matrix = scene.rigid_xform(skin, time)
                    op = UsdGeom.Xformable(baked.GetPrimAtPath(skin.path)).GetOrderedXformOps()[0]
                    op.Set(_gf_matrix(matrix), Usd.TimeCode.Default() if skin.path in static else code)
            if progress is not None:
                progress(done, len(times))
    finally:
        for baker in bakers:
            baker.close()
    _unbind(baked, scene)
    if len(times) > 1:
        baked.SetStartTimeCode(min(times[0], baked.GetStartTimeCode()))
        baked.SetEndTimeCode(max(times[-1], baked.GetEndTimeCode()))
    if clipped:
        writers.hand_over()  # every layer named; the writers write the last ones while this layer is exported
        writers.author(baked, _take_defaults(baked, [b.skin.path for b in clipped]))
    layer = baked.GetRootLayer()
    del baked  # no stage composes the layer now: its sublayer (in the clips folder) is not there yet
    if clipped:
        layer.subLayerPaths.append(writers.rest_layer)
    with atomic_path(output) as temporary:
        # The temporary name keeps the output's suffix, so the layer is written in its format.
        layer.Export(str(temporary), args={"format": _format(output)})
        if clipped:
            writers.finish()
            writers.commit()
    return BakeReport(
        output=output,
        frames=() if static >= {s.path for s in scene.skins} else tuple(times),
        point_prims=tuple(s.path for s in points_skins),
        xform_prims=tuple(s.path for s in xform_skins),
        notices=tuple(scene.notices),
        clips=clip_folder(output) if clipped else None,
    )


def _normal_count(baker: _SkinBaker) -> int:
    return 0 if baker.rest_normals is None else len(baker.rest_normals)


def _clip_frame(writers: ClipWriters, bakers: list, time: float) -> None:
    """The clipped prims' points and normals at ``time``, computed into the clip writers' buffer."""
    rows = writers.frame(time)
    for baker, prim in zip(bakers, writers.prims, strict=True):
        points = rows[prim.offset : prim.offset + prim.point_count]
        _, normals = baker.frame(time, out=points)
        if prim.normal_count and normals is not None:
            rows[prim.offset + prim.point_count : prim.offset + prim.point_count + prim.normal_count] = normals
    writers.frame_done()


def _take_defaults(stage, paths: list[str]) -> dict[str, dict]:
    """The default values of the clipped prims' points, normals and extent, cleared from ``stage`` (a
    local default would hide the clips' samples): prim path -> attribute name -> value."""
    from pxr import UsdGeom

    defaults = {}
    for path in paths:
        geometry = UsdGeom.PointBased(stage.GetPrimAtPath(path))
        values = {}
        for name, attribute in (("points", geometry.GetPointsAttr()), ("normals", geometry.GetNormalsAttr()),
                                ("extent", geometry.GetExtentAttr())):  # fmt: skip
            if attribute and attribute.HasAuthoredValue():
                value = attribute.Get()
                if value is not None:
                    values[name] = value
                attribute.ClearDefault()
        defaults[path] = values
    return defaults


def _format(output: Path) -> str:
    """The Sdf file format a baked file is written in (``.usd`` is crate, as usd-core writes it)."""
    return "usda" if output.suffix.lower() == ".usda" else "usdc"


def _gf_matrix(matrix: np.ndarray):
    from pxr import Gf

    return Gf.Matrix4d(*(float(v) for v in np.asarray(matrix, dtype=np.float64).reshape(-1)))


def _uninstance(stage, paths: list[str]) -> None:
    """Make every instance that holds a skinned prim an ordinary prim, so that its prims can take the
    baked samples (BakeSkinning skips instances; a bake should not)."""
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        while prim and prim.IsInstanceProxy():
            ancestor = prim.GetParent()
            while ancestor and not ancestor.IsInstance():
                ancestor = ancestor.GetParent()
            if not ancestor:
                break
            ancestor.SetInstanceable(False)
            prim = stage.GetPrimAtPath(path)


def _unbind(stage, scene: UsdScene) -> None:
    """Take the skinning off, as BakeSkinning does: SkelRoots become Xforms, baked prims bind no skeleton."""
    from pxr import Usd, UsdSkel

    roots = [p.GetPath() for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)]
    for path in roots:  # collected first: retyping a prim recomposes the stage under a traversal
        prim = stage.GetPrimAtPath(path)
        if prim and not prim.IsInstanceProxy():
            prim.SetTypeName("Xform")
    for skin in scene.skins:
        prim = stage.GetPrimAtPath(skin.path)
        if prim and not prim.IsInstanceProxy():
            relationship = prim.GetRelationship("skel:skeleton")
            if relationship:
                relationship.SetTargets([])
            else:
                prim.CreateRelationship("skel:skeleton").SetTargets([])
