"""A source's skins and how they are deformed together: :class:`Skin` (a mesh, its capture and what
its source knows of it), :func:`combined_mesh` (the skins as one mesh a frame), their poses evaluated and
checked once, and the skins joined into as few deformers as their methods allow (one for a glTF asset or
a UsdSkel stage of one method).

:func:`frame_poses` evaluates every frame's poses once, before the first frame is deformed, and checks
them (a sequence never stops half-way with frames written); the frame loop uses what it returns.
:func:`skin_groups` joins the skins that can share a Deformer, as a crowd does
(:func:`warp_skin.model.capture.concatenate_captures`): their points, regions, blend shapes, faces and
normals one after the other, so that a frame of a 19-mesh asset is one per-region and one per-point
launch, not 19 of each. Skins share a Deformer when they blend by the same method and none has an object
transform of its own (a deformer applies one object transform to all its points).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import RigError, WarpSkinError
from ..model.capture import Capture, concatenate_captures
from ..model.checks import finite_array
from ..model.shapes import BlendShapes

__all__ = ["FramePoses", "Skin", "SkinGroup", "combined_mesh", "frame_poses", "mesh_skin", "skin_groups"]


@dataclass(eq=False)
class Skin:
    """One deformable mesh of a source.

    Attributes:
        name: for messages (``"arm.obj"``, ``"Hand/0"``).
        mesh: its rest mesh (:class:`warp_skin.Mesh`): points, faces, normals, point attributes.
        capture: its capture, made for the mesh's points.
        shapes: its blend shapes (:class:`~warp_skin.BlendShapes`), applied before skinning, or None.
        method: the skinning method its file asks for (a USD prim's ``skinningMethod``), used where a
            run's method is the default ``"linear"``; None: the run's.
        parents: shape [region_count], int64: each region's parent region (-1: a root) where the source
            knows a hierarchy (a glTF skin's nodes, a KineFX capture's ``capt_parents``), or None.
        uvs: shape [point_count, 2]: texture coordinates a point (origin at the bottom left, as USD,
            OBJ and Houdini have them) where the source has them per point (a glTF's TEXCOORD_0, a
            Houdini point ``uv``), or None.
    """

    name: str
    mesh: object
    capture: Capture
    shapes: object = None
    method: str | None = None
    parents: np.ndarray | None = None
    uvs: np.ndarray | None = None


def mesh_skin(mesh, capture: Capture) -> Skin:
    """A mesh file's skin, with the hierarchy a Houdini file's KineFX capture carries and its point UVs."""
    parents = uvs = None
    if getattr(mesh, "houdini", None) is not None:
        from ..io.houdini import capture_hierarchy

        parents = capture_hierarchy(mesh.houdini, capture)
        uv = mesh.houdini.numeric("point", "uv")
        uvs = None if uv is None or uv.ndim != 2 or uv.shape[1] < 2 else np.asarray(uv[:, :2], np.float64)
    return Skin(str(getattr(mesh, "source", None) or "mesh"), mesh, capture, parents=parents, uvs=uvs)


def combined_mesh(skins: list[Skin]):
    """The skins' meshes as one (points, faces, normals concatenated), for one file per frame; a single
    skin's own mesh as it is (an OBJ keeps its file structure)."""
    from ..io.mesh import Mesh

    if len(skins) == 1:
        return skins[0].mesh
    meshes = [skin.mesh for skin in skins]
    offsets = np.cumsum([0] + [m.point_count for m in meshes])
    normals = normal_points = None
    if all(m.has_point_normals for m in meshes):
        normals = np.concatenate([m.normals for m in meshes])
        normal_points = np.concatenate([m.normal_points + offsets[i] for i, m in enumerate(meshes)])
    return Mesh(
        points=np.concatenate([m.points for m in meshes]),
        faces=np.concatenate([m.faces + offsets[i] for i, m in enumerate(meshes)]),
        normals=normals,
        normal_points=normal_points,
        parts=tuple((skin.name, skin.mesh.point_count) for skin in skins),
    )


POSE_WINDOW = 256
"""Frames whose poses a source evaluates in one call (a glTF clip walks its node tree once for them)."""


@dataclass(frozen=True)
class FramePoses:
    """One frame's checked poses, per skin of the source.

    Attributes:
        frame: the frame number.
        xforms: per skin, shape [region_count, 4, 4] float32: its regions' world transforms (resolved to
            ``pCaptPath`` order and within float32's range: what the deformer uploads).
        objects: per skin, shape [4, 4] float64, or None (the identity).
        shape_weights: per skin, shape [shape_count] float32 (resolved by name), or None: no weights
            this frame (the shapes rest).
    """

    frame: float
    xforms: tuple
    objects: tuple
    shape_weights: tuple


def _source_poses(source, frames: list) -> list:
    """Each frame's ``source.poses(frame)``, through ``source.poses_at`` where the source has it."""
    if hasattr(source, "poses_at"):
        return source.poses_at(frames)
    return [source.poses(frame) for frame in frames]


def _source_shape_weights(source, frame: float) -> list:
    """Each skin's blend shape weights at a frame, from sources that animate them (else all None)."""
    if hasattr(source, "shape_weights"):
        return source.shape_weights(frame)
    return [None] * len(source.skins)


def _checked(source, frames: list, poses: list, shape_weights) -> list[FramePoses]:
    """The frames' poses checked, each skin's transforms resolved for all the frames at once where they
    are arrays (one check of the lot, not one a frame)."""
    skins = source.skins
    per_skin = []
    for i, skin in enumerate(skins):
        given = [p[i][0] for p in poses]
        if all(isinstance(g, np.ndarray) for g in given) and len({g.shape for g in given}) == 1:
            resolved = skin.capture.resolve_xforms(np.stack(given)).reshape(len(frames), -1, 4, 4)
        else:
            resolved = np.stack([skin.capture.resolve_xforms(g).reshape(-1, 4, 4) for g in given])
        per_skin.append(finite_array("xforms", resolved, error=RigError).astype(np.float32))
    out = []
    for b, (frame, pose) in enumerate(zip(frames, poses, strict=True)):
        weights = _source_shape_weights(source, frame)
        objects, shapes = [], []
        for i, (skin, (_, object_xform)) in enumerate(zip(skins, pose, strict=True)):
            if object_xform is not None:
                object_xform = finite_array("object_xform", object_xform, error=RigError)
            objects.append(object_xform)
            wanted = shape_weights if weights[i] is None else weights[i]
            shapes.append(None if skin.shapes is None or wanted is None else skin.shapes.resolve_weights(wanted)[0])
        out.append(FramePoses(frame, tuple(x[b] for x in per_skin), tuple(objects), tuple(shapes)))
    return out


def frame_poses(source, frames: list, shape_weights=None) -> list[FramePoses]:
    """Every frame's poses, evaluated once and checked (see the module docstring), :data:`POSE_WINDOW`
    frames at a time; a run holds them all (64 bytes a region a frame: 13 MB for 1,000 frames of 200
    regions).

    Args:
        source: a pose source (``skins``, ``poses(frame)``, optionally ``poses_at(frames)`` and
            ``shape_weights(frame)``).
        frames: the frame numbers.
        shape_weights: weights for skins with blend shapes whose source does not animate them.

    Raises:
        WarpSkinError: the first frame whose poses fail, named (``frame 12: xforms[...]: ...``).
    """
    out = []
    for start in range(0, len(frames), POSE_WINDOW):
        window = frames[start : start + POSE_WINDOW]
        try:
            poses = _source_poses(source, window)
            out += _checked(source, window, poses, shape_weights)
        except WarpSkinError:
            for frame in window:  # the window failed: the first frame at fault, named
                try:
                    _checked(source, [frame], [source.poses(frame)], shape_weights)
                except WarpSkinError as error:
                    raise type(error)(f"frame {frame:g}: {error}") from None
            raise
    return out


@dataclass(eq=False)
class SkinGroup:
    """Skins of a source deformed by one Deformer.

    Attributes:
        members: the skins' numbers in the source, in order.
        parts: the members' own skins.
        skin: the one skin they make (a member's own skin when alone; else the members joined:
            :func:`warp_skin.pipeline.animation.combined_mesh`, their captures and blend shapes
            concatenated).
        method: the skinning method of its members.
        point_ranges: per member, its (first point, end) in the group's points.
        normal_ranges: per member, its (first normal, end) in the group's normals (None without normals).
    """

    members: list
    parts: list
    skin: object
    method: str
    point_ranges: list
    normal_ranges: list | None

    def xforms(self, poses: Sequence[FramePoses]) -> np.ndarray:
        """shape [len(poses), region_count, 4, 4] float32: the members' transforms side by side."""
        if len(self.members) == 1:
            return np.stack([p.xforms[self.members[0]] for p in poses])
        return np.stack([np.concatenate([p.xforms[m] for m in self.members]) for p in poses])

    def objects(self, poses: Sequence[FramePoses]) -> np.ndarray | None:
        """shape [len(poses), 4, 4]: the one member's object transforms (identity where None), or None."""
        found = [p.objects[self.members[0]] for p in poses] if len(self.members) == 1 else [None]
        if all(o is None for o in found):
            return None
        return np.stack([np.eye(4) if o is None else o for o in found])

    def shape_weights(self, poses: Sequence[FramePoses]) -> np.ndarray | None:
        """shape [len(poses), shape_count] float32: the members' weights side by side (0 where a frame
        gives a member none), or None where no frame gives any."""
        shaped = [
            (m, s.shapes.shape_count) for m, s in zip(self.members, self.parts, strict=True) if s.shapes is not None
        ]
        if not any(p.shape_weights[m] is not None for p in poses for m, _ in shaped):
            return None
        rows = []
        for p in poses:
            weights = [np.zeros(n, np.float32) if p.shape_weights[m] is None else p.shape_weights[m] for m, n in shaped]
            rows.append(np.concatenate(weights))
        return np.stack(rows)


def _effective_method(skin, method: str) -> str:
    return skin.method if method == "linear" and skin.method else method


def skin_groups(skins: list, method: str, poses: Sequence[FramePoses]) -> list[SkinGroup]:
    """The source's skins joined into groups that share a Deformer (see the module docstring), in the
    order of their first member."""
    keys: dict = {}
    for i, skin in enumerate(skins):
        own_object = any(p.objects[i] is not None for p in poses)
        key = ("alone", i) if own_object else ("method", _effective_method(skin, method))
        keys.setdefault(key, []).append(i)
    groups = []
    for members in keys.values():
        parts = [skins[m] for m in members]
        if len(parts) == 1:
            joined = parts[0]
        else:
            labels = [str(m) for m in members]
            shapes = None
            if any(s.shapes is not None for s in parts):
                shapes = BlendShapes.concatenate([(s.shapes, s.mesh.point_count) for s in parts], labels)
            joined = Skin(
                name=", ".join(s.name for s in parts),
                mesh=combined_mesh(parts),
                capture=concatenate_captures([s.capture for s in parts], labels),
                shapes=shapes,
                method=parts[0].method,
            )
        bounds = np.cumsum([0] + [s.mesh.point_count for s in parts])
        normal_ranges = None
        if all(s.mesh.has_point_normals for s in parts):
            normal_bounds = np.cumsum([0] + [len(s.mesh.normals) for s in parts])
            normal_ranges = [(int(a), int(b)) for a, b in zip(normal_bounds[:-1], normal_bounds[1:], strict=True)]
        groups.append(
            SkinGroup(
                members=members,
                parts=parts,
                skin=joined,
                method=_effective_method(parts[0], method),
                point_ranges=[(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)],
                normal_ranges=normal_ranges,
            )
        )
    return groups
