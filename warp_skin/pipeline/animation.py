"""The frame pipeline: a source of poses, one reused Deformer per skin, and writers, for every input kind.

A *source* says which skins it has and, for a frame, each skin's region transforms:

- :class:`RigSource`: a mesh, its capture and a rig with animation channels;
- :class:`GltfSource`: every skinned mesh of a glTF asset and one of its clips;
- :class:`PoseSequenceSource`: a mesh, its capture and a pose file's frames.

:func:`animate_frames` deforms any source's frames, ``batch`` frames a call, with one
:class:`~warp_skin.Deformer` per skin made once and reused; every option (method, normalize, group,
blend attribute, normals) means the same for every source, or is refused naming the option and the
source. :func:`write_frames` writes the results: one OBJ/PLY per frame (``$F`` tokens, missing folders
created) or one USD point cache.

A frame flows: source (poses) -> Deformer (device) -> :class:`Frame` (host arrays) -> writer (file).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import make_folders
from ..errors import UsageError
from ..model.capture import Capture, region_parents
from ..model.checks import finite_number, positive_number
from ..model.rig import Rig
from .scene import Skin, combined_mesh, mesh_skin

__all__ = [
    "Frame",
    "GltfSource",
    "PoseSequenceSource",
    "RigSource",
    "Skin",
    "animate",
    "animate_frames",
    "combined_mesh",
    "expand_frame_tokens",
    "has_frame_token",
    "houdini_attribute_changes",
    "weight_colors",
    "write_frames",
]

_FRAME_TOKEN = re.compile(r"\$\{?(FF|F(\d*))\}?")


def expand_frame_tokens(pattern: str, frame: float) -> str:
    """Houdini's frame tokens: ``$F`` (integer frame), ``$F4`` (zero-padded to 4), ``$FF`` (float frame)."""

    def replace(match: re.Match) -> str:
        if match.group(1) == "FF":
            return f"{frame:g}"
        width = int(match.group(2) or 0)
        return f"{int(round(frame)):0{width}d}"

    return _FRAME_TOKEN.sub(replace, pattern)


def has_frame_token(pattern: str) -> bool:
    """Whether a file name holds a ``$F``, ``$F4`` or ``$FF`` token."""
    return bool(_FRAME_TOKEN.search(pattern))


@dataclass(eq=False)
class Frame:
    """One deformed frame of a source, all skins in one array (in the order of the source's skins).

    Attributes:
        frame: the frame number.
        points: shape [point_count, 3], float32.
        normals: shape like the combined mesh's normals, or None when the mesh has none or normals
            were not asked for.
        velocities: shape [point_count, 3], units per second, or None (see :func:`with_velocities`).
        attributes: a Houdini skin's point and vertex attributes that the deformation changes,
            ``{(klass, name): values or None}`` (None: dropped, see
            :func:`warp_skin.io.houdini.deformable_attributes`), or None when not asked for.
        buffer: (batch, index): the reused host batch (:class:`~warp_skin.pipeline.deforming.HostBatch`)
            whose arrays ``points`` and ``normals`` view, for :meth:`release`; None for fresh arrays.
    """

    frame: float
    points: np.ndarray
    normals: np.ndarray | None
    velocities: np.ndarray | None = None
    attributes: dict | None = None
    buffer: tuple | None = dataclasses.field(default=None, repr=False)

    def release(self) -> None:
        """Done with this frame's points and normals: with ``animate_frames(reuse_buffers=...)`` their
        memory may now be written by a later batch (read them no more); otherwise nothing happens."""
        if self.buffer is not None:
            batch, index = self.buffer
            batch.release(index)


class RigSource:
    """A mesh and its capture, posed by a rig's channels (frame numbers as the rig's keys)."""

    def __init__(self, mesh, capture: Capture, rig: Rig, *, name: str = "rig"):
        capture.check_point_count(mesh.point_count, what=f"mesh {getattr(mesh, 'source', None) or 'mesh'}")
        rig.check_capture(capture)
        self.name = name
        self.rig = rig
        self.skins = [mesh_skin(mesh, capture)]
        self.fps = rig.fps

    def default_frames(self) -> list[float]:
        first, last = self.rig.frame_range()
        return [float(f) for f in np.arange(first, last + 1)]

    def poses(self, frame: float) -> list[tuple[np.ndarray, np.ndarray | None]]:
        return [(self.rig.region_xforms(frame), None)]


class GltfSource:
    """Every skinned mesh of a glTF asset, posed by one clip: frame F is at time (F - 1) / fps."""

    def __init__(self, asset, clip: str, fps: float = 24.0):
        if clip not in asset.durations:
            raise UsageError(f"clip: no clip {clip!r} (clips: {', '.join(asset.animations) or 'none'})")
        fps = positive_number("fps", fps, error=UsageError)
        self.name = f"glTF {Path(asset.path).name}"
        self.asset = asset
        self.clip = clip
        self.fps = float(fps)
        self.skins = [
            Skin(
                m.name,
                m.to_mesh(),
                m.capture,
                m.shapes,
                parents=region_parents(m.joint_nodes, asset.node_parents),
                uvs=None if m.uvs is None else np.column_stack([m.uvs[:, 0], 1.0 - m.uvs[:, 1]]),
            )  # glTF's UV origin is the top left
            for m in asset.meshes
        ]

    def for_clip(self, clip: str) -> GltfSource:
        """The same asset posed by another of its clips, at the same fps."""
        return GltfSource(self.asset, clip, self.fps)

    def default_frames(self) -> list[float]:
        last = 1 + int(np.ceil(self.asset.durations[self.clip] * self.fps - 1e-9))
        return [float(f) for f in range(1, last + 1)]

    def poses(self, frame: float) -> list[tuple[np.ndarray, np.ndarray | None]]:
        return self.poses_at([frame])[0]

    def poses_at(self, frames: list[float]) -> list[list[tuple[np.ndarray, None]]]:
        """:meth:`poses` of many frames, the clip's node tree walked once for all of them."""
        worlds = self.asset.node_worlds_at(self.clip, (np.asarray(frames, dtype=np.float64) - 1.0) / self.fps)
        return [[(at[m.joint_nodes], None) for m in self.asset.meshes] for at in worlds]

    def shape_weights(self, frame: float) -> list[np.ndarray | None]:
        """Each skin's morph weights at the frame (None for a skin without morph targets)."""
        return [m.shape_weights(self.clip, (frame - 1.0) / self.fps) for m in self.asset.meshes]


class UsdSource:
    """Every point-based skinned prim of a UsdSkel stage (:func:`warp_skin.load_usd`), posed by its
    animations; frame F is time code F. Points come out in world space (the skeleton's local-to-world
    folded into the joints' transforms: exact for linear blending, and for dual quaternions under a
    rigid or uniformly scaled skeleton transform); a prim with blend shapes and no joints moves by its
    own transform. Implicit gprims (a Sphere) have no points to write and are left out by name."""

    def __init__(self, scene):
        self.scene = scene
        self.name = f"USD {Path(scene.path).name}"
        self.fps = float(scene.stage.GetFramesPerSecond() or scene.fps)
        self.usd_skins = [s for s in scene.skins if s.mesh is not None]
        self.skipped = [s.path for s in scene.skins if s.mesh is None]
        self.skins = [
            Skin(s.path, bound_mesh(s), s.capture, None if s.shapes is None else bound_shapes(s), s.method)
            for s in self.usd_skins
        ]

    def default_frames(self) -> list[float]:
        return self.scene.frames()

    def poses(self, frame: float) -> list[tuple[np.ndarray, np.ndarray | None]]:
        poses = []
        for skin in self.usd_skins:
            xforms = self.scene.skinning_xforms(skin, frame)
            poses.append((xforms @ self.scene.to_world(skin, frame), None))
        return poses

    def shape_weights(self, frame: float) -> list[np.ndarray | None]:
        return [self.scene.shape_weights(skin, frame) for skin in self.usd_skins]


def bound_mesh(skin):
    """A USD prim's rest mesh with its geomBindTransform applied (what the skinning transforms move)."""
    from ..io.mesh import Mesh

    bind = skin.geom_bind
    mesh = skin.mesh
    normals = None
    if mesh.normals is not None:
        moved = mesh.normals @ np.linalg.inv(bind[:3, :3]).T
        normals = moved / np.maximum(np.linalg.norm(moved, axis=1, keepdims=True), 1e-30)
    return Mesh(
        points=mesh.points @ bind[:3, :3] + bind[3, :3],
        faces=mesh.faces,
        normals=normals,
        normal_points=mesh.normal_points,
        source=mesh.source,
    )


def bound_shapes(skin):
    """The prim's blend shapes with their offsets moved by the geomBindTransform's 3x3."""
    return skin.shapes.transformed(skin.geom_bind[:3, :3])


class _AssetPose:
    """A glTF asset's meshes (skinned or rigid) at one time of a clip: a source of one frame, 0."""

    def __init__(self, asset, skins: list, animation: str | None, time: float):
        self.asset, self.skins, self.animation, self.time = asset, skins, animation, time
        self.name = f"glTF {Path(asset.path).name}"

    def poses(self, frame: float) -> list[tuple[np.ndarray, None]]:
        worlds = self.asset.node_worlds(self.animation, self.time)
        return [(worlds[m.joint_nodes], None) for m in self.asset.meshes]

    def shape_weights(self, frame: float) -> list[np.ndarray | None]:
        return [m.shape_weights(self.animation, self.time) for m in self.asset.meshes]


def _asset_skins(asset) -> list[Skin]:
    return [Skin(m.name, m.to_mesh(), m.capture, m.shapes) for m in asset.meshes]


def gltf_deformers(asset, *, device=None):
    """Every mesh of a glTF asset (skinned or rigid) with its morph targets on ``device``, in one
    :class:`~warp_skin.pipeline.deforming.SceneDeformer` (one Deformer for them all): made once and
    passed to :func:`deform_gltf` call after call."""
    from .deforming import SceneDeformer
    from .scene import skin_groups

    skins = _asset_skins(asset)
    return SceneDeformer(skin_groups(skins, "linear", []), device=device)


def deform_gltf(asset, animation: str | None = None, time: float = 0.0, *, device=None, deformers=None) -> list:
    """Every mesh of a glTF asset deformed at ``time`` seconds of a clip (None: the rest pose of the nodes).

    Args:
        asset: from :func:`warp_skin.load_gltf`.
        animation: a clip's name, or None.
        time: seconds into the clip.
        device: Warp device (for the deformers made here).
        deformers: from :func:`gltf_deformers`, reused; None makes them for this call.

    Returns:
        a list of shape [point_count, 3] arrays, one per mesh in the asset's order (views of one array).
    """
    from ..errors import WarpSkinError
    from .scene import frame_poses

    scene = gltf_deformers(asset, device=device) if deformers is None else deformers
    try:
        at = _AssetPose(asset, scene.skins, animation, time)
        points, _ = scene.deform(frame_poses(at, [0.0]))
    except WarpSkinError as error:  # e.g. transforms that overflow as the hierarchy composes them
        message = str(error).removeprefix("frame 0: ")
        raise type(error)(message if str(asset.path) in message else f"{asset.path}: {message}") from None
    finally:
        if deformers is None:
            scene.close()
    bounds = np.cumsum([len(m.rest_points) for m in asset.meshes])[:-1]
    return np.split(points[0], bounds)


class PoseSequenceSource:
    """A mesh and its capture, posed by a pose file's frames (``{frame: Pose}``)."""

    def __init__(self, mesh, capture: Capture, poses: dict, *, name: str = "pose file"):
        from ..errors import WarpSkinError

        capture.check_point_count(mesh.point_count, what=f"mesh {getattr(mesh, 'source', None) or 'mesh'}")
        for frame, pose in poses.items():
            try:
                capture.resolve_xforms(pose.xforms)  # a pose for another rig fails before anything is written
            except WarpSkinError as error:
                at = f"frame {frame:g}: " if len(poses) > 1 else ""
                raise type(error)(f"{name}: {at}{error}") from None
        self.name = name
        self.skins = [mesh_skin(mesh, capture)]
        self._poses = poses
        self.fps = 24.0

    def default_frames(self) -> list[float]:
        return list(self._poses)

    def poses(self, frame: float) -> list[tuple[np.ndarray, np.ndarray | None]]:
        if frame not in self._poses:
            raise UsageError(f"frames: the {self.name} has no frame {frame:g}")
        pose = self._poses[frame]
        return [(pose.xforms, pose.object_xform)]


def _split(name: str, values, skins: list[Skin], source_name: str) -> list:
    """A per-point array over all skins' points, as one array per skin."""
    total = sum(skin.mesh.point_count for skin in skins)
    values = np.asarray(values)
    if values.shape[0] != total:
        raise UsageError(f"{name}: {values.shape[0]} values for the {source_name}'s {total} points")
    bounds = np.cumsum([0] + [skin.mesh.point_count for skin in skins])
    return [values[bounds[i] : bounds[i + 1]] for i in range(len(skins))]


def _group_masks(group, skins: list[Skin], source_name: str) -> list | None:
    """The group (point numbers over all skins, or a boolean mask) as one boolean mask per skin."""
    if group is None:
        return None
    total = sum(skin.mesh.point_count for skin in skins)
    values = np.asarray(group)
    if values.dtype == bool:
        mask = values
    else:
        numbers = values.astype(np.int64).reshape(-1)
        if numbers.size and (numbers.min() < 0 or numbers.max() >= total):
            raise UsageError(
                f"group: point {int(numbers.max())} is out of range for the {source_name}'s {total} points"
            )
        mask = np.zeros(total, dtype=bool)
        mask[numbers] = True
    return _split("group", mask, skins, source_name)


def _blend_values(blend, skins: list[Skin], source_name: str) -> list:
    """Per skin, the blend amounts: from a point attribute's name (mesh or capture) or an array over all points."""
    if not isinstance(blend, str):
        return _split("blend", np.asarray(blend, dtype=np.float32).reshape(-1), skins, source_name)
    values = []
    for skin in skins:
        attributes = getattr(skin.mesh, "point_attributes", {}) or {}
        if blend in attributes:
            values.append(np.asarray(attributes[blend], dtype=np.float32).reshape(-1))
        elif blend in skin.capture.extra:
            values.append(skin.capture.extra[blend])
        else:
            raise UsageError(f"blend: the {source_name} ({skin.name}) has no point attribute {blend!r}")
    return values


def animate_frames(
    source,
    frames: Iterable[float] | None = None,
    *,
    method: str = "linear",
    normalize: bool = True,
    group=None,
    blend=None,
    normals: bool = True,
    batch: int = 8,
    device=None,
    threads: int | None = None,
    smooth_iterations: int = 10,
    smooth_step: float = 0.5,
    pinned=None,
    shape_weights=None,
    attributes: bool = False,
    reuse_buffers: int | None = None,
) -> Iterator[Frame]:
    """Deform a source's frames, ``batch`` at a time, one Deformer per skin made once and reused.

    Args:
        source: a :class:`RigSource`, :class:`GltfSource` or :class:`PoseSequenceSource`.
        frames: frame numbers (fractional allowed); None is the source's own range.
        method: ``"linear"``, ``"dual_quaternion"``, ``"blend"`` or ``"delta_mush"`` (normals then come
            from the deformed surface: area-weighted point normals of its triangles).
        normalize: divide weights by their sum; off keeps the residual at rest.
        group: point numbers over all skins' points (in the source's skin order), or a boolean mask;
            only these move.
        blend: for ``method="blend"``: a point attribute's name (on the mesh or the capture) or an array
            over all points; 0 = linear ... 1 = dual quaternion.
        normals: deform the meshes' normals (when every skin has them).
        batch: frames deformed per call (a pose axis): the fixed cost of a call is paid once a batch.
        device: Warp device; threads: CPU chunks (see :class:`~warp_skin.Deformer`).
        smooth_iterations, smooth_step, pinned: Delta Mush's settings (see :meth:`Deformer.deform_delta_mush`);
            ``pinned`` like ``group``, over all skins' points.
        shape_weights: blend shape weights for every frame (a mapping name -> weight, or one a shape),
            for skins with blend shapes whose source does not animate them (a glTF clip does).
        attributes: also deform a Houdini skin's typed vector attributes (``v``, ``up``, ``pprevious``,
            vertex normals other than N...) as Houdini's Bone Deform does, and drop its rotations
            (``orient``), into :attr:`Frame.attributes` (see :func:`houdini_attribute_changes`). Delta
            Mush moves points, not vectors: their vectors follow the linear blend.
        reuse_buffers: None (default): every batch's frames are fresh arrays. A number: the frames the
            caller keeps unreleased at most while the next batch is computed; the frames' points and
            normals are then views of host arrays reused batch after batch (page-locked on CUDA:
            :class:`~warp_skin.pipeline.deforming.HostBuffers`), and a batch's arrays are written
            again only once each of its frames is released (:meth:`Frame.release`). ``write_frames`` releases a
            frame once its file is written. Where no reused batch is free, or the results cannot be
            written in place (several skin groups, Delta Mush, OBJ normals of face corners), the batch
            gets fresh arrays.

    Yields:
        a :class:`Frame` per frame, in order.
    """
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise UsageError(f"batch: {batch!r} (a whole number, at least 1)")
    if reuse_buffers is not None and (
        isinstance(reuse_buffers, bool) or not isinstance(reuse_buffers, int) or reuse_buffers < 0
    ):
        raise UsageError(f"reuse_buffers: {reuse_buffers!r} (a whole number of frames, or None)")
    frame_list = source.default_frames() if frames is None else [_frame_number(f) for f in frames]
    skins = source.skins
    masks = _group_masks(group, skins, source.name)
    mush = method == "delta_mush"
    pins = _group_masks(pinned, skins, source.name) if mush else None
    if pinned is not None and not mush:
        raise UsageError(f"pinned: given, but method is {method!r} (it is for method='delta_mush')")
    if mush:
        from ..device.mush import check_settings

        check_settings(smooth_iterations, smooth_step, ("smooth_iterations", "smooth_step"))
    blends = _blend_values(blend, skins, source.name) if method == "blend" else None
    if method != "blend" and blend is not None:
        raise UsageError(f"blend: given, but method is {method!r} (it is for method='blend')")
    deform_normals = normals and all(skin.mesh.has_point_normals for skin in skins)
    if shape_weights is not None and not any(skin.shapes is not None for skin in skins):
        raise UsageError(f"shape_weights: the {source.name}'s meshes have no blend shapes")
    for skin in skins:
        if skin.shapes is not None and shape_weights is not None:
            skin.shapes.resolve_weights(shape_weights)  # an unknown name fails before any frame
    from .scene import frame_poses, skin_groups

    poses = frame_poses(source, frame_list, shape_weights)  # evaluated and checked once, used below
    groups = skin_groups(skins, method, poses)
    from .deforming import SceneDeformer

    scene = SceneDeformer(groups, device=device, threads=threads, blends=blends, mush=mush, normals=deform_normals)
    changes = houdini_attribute_changes(skins) if attributes else None
    ring = _host_buffers(reuse_buffers, batch, scene)
    try:
        for start in range(0, len(frame_list), batch):
            chunk = poses[start : start + batch]
            shapes = None if ring is None else scene.out_shapes(len(chunk))
            lent = None if shapes is None else ring.take(shapes, len(chunk))
            points, moved_normals = scene.deform(
                chunk,
                normalize=normalize,
                masks=masks,
                pins=pins,
                smoothing=(smooth_iterations, smooth_step),
                out=None if lent is None else lent[1],
            )
            deformed_attributes = None
            if changes is not None:  # one Houdini skin: one group
                options = scene.options(0, chunk, normalize=normalize, masks=masks)
                linear = {**options, "method": "linear"} if mush else options
                deformed_attributes = _deformed_attributes(
                    scene.deformers[0], skins[0].mesh, changes, groups[0].xforms(chunk), points, linear
                )
            for b, pose in enumerate(chunk):
                yield Frame(
                    frame=pose.frame,
                    points=points[b],
                    normals=None if moved_normals is None else moved_normals[b],
                    attributes=None
                    if deformed_attributes is None
                    else {key: None if values is None else values[b] for key, values in deformed_attributes.items()},
                    buffer=None if lent is None else (lent[0], b),
                )
    finally:
        scene.close()


def _host_buffers(reuse_buffers, batch: int, scene):
    """The ring of host batches ``animate_frames`` deforms into (page-locked for a CUDA device), or None."""
    if reuse_buffers is None:
        return None
    from .deforming import HostBuffers

    cuda = any(deformer.device.is_cuda for deformer in scene.deformers)
    return HostBuffers.for_frames(reuse_buffers, batch, pinned=cuda)


def houdini_attribute_changes(skins: list[Skin]):
    """What deforming a source's Houdini skin does to its other attributes
    (:class:`warp_skin.io.houdini.AttributeChanges`), or None when the source is not one Houdini skin."""
    if len(skins) != 1 or getattr(skins[0].mesh, "houdini", None) is None:
        return None
    from ..io.houdini import deformable_attributes

    return deformable_attributes(skins[0].mesh.houdini)


def _deformed_attributes(deformer, mesh, changes, xforms: np.ndarray, points, options: dict) -> dict:
    """``{(klass, name): [batch, count, 3] or None}``: a Houdini skin's typed vectors deformed with its
    points (positions typed as points move with their point's blended transform), rotations dropped."""
    geometry = mesh.houdini
    out: dict = {(klass, name): None for klass, name in changes.dropped}
    vertex_points = None
    for klass, name, kind in changes.deformed:
        values = geometry.numeric(klass, name).astype(np.float64)
        owners = None
        if klass == "vertex":
            vertex_points = geometry.vertex_points() if vertex_points is None else vertex_points
            owners = vertex_points
        if kind == "point":
            # q' = M q = M (q - p) + M p: the offset from the point deformed as a direction, plus the point.
            rest = mesh.points if owners is None else mesh.points[owners]
            offsets = deformer.deform_vectors(values - rest, xforms, kind="vector", vector_points=owners, **options)
            out[(klass, name)] = offsets + (points if owners is None else points[:, owners])
        else:
            out[(klass, name)] = deformer.deform_vectors(values, xforms, kind=kind, vector_points=owners, **options)
    return out


def check_velocity_output(output, frames: list) -> None:
    """Velocities for ``output``: refused before anything is written where they cannot be had (an OBJ
    holds none; they need two or more frames, in increasing order)."""
    if str(output).lower().endswith(".obj"):
        raise UsageError(f"velocities: OBJ files cannot hold velocities ({output}); write .ply, .usd or a Houdini file")
    if len(frames) < 2 or any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
        raise UsageError("velocities: needs two or more frames, in increasing order")


def with_velocities(frames: Iterable[Frame], fps: float) -> Iterator[Frame]:
    """The frames with point velocities, in model units per second at ``fps`` frames per second.

    Central differences of the deformed points over the frames themselves, ``(P[i+1] - P[i-1]) /
    (t[i+1] - t[i-1])``, one-sided at the first and last frame: what a motion-blurred render of this
    cache sees (a frame's velocity is the motion through it, blend shapes, DQS and all), and the same for
    every method, rather than the analytic derivative of one blend. Holds one frame back.

    Raises:
        UsageError: fewer than two frames, or frame numbers that do not increase.
    """
    fps = positive_number("fps", fps, error=UsageError)

    def finished(before: Frame, frame: Frame, after: Frame) -> Frame:
        seconds = (after.frame - before.frame) / fps
        velocities = (after.points.astype(np.float64) - before.points) / seconds
        # Held past the consumer's release of it (a neighbour's velocity reads it): never released.
        return dataclasses.replace(frame, velocities=velocities.astype(np.float32), buffer=None)

    previous = current = None
    for frame in frames:
        if current is not None and frame.frame <= current.frame:
            raise UsageError(f"velocities: frame {frame.frame:g} after {current.frame:g}: frames must increase")
        if current is not None:
            yield finished(current if previous is None else previous, current, frame)  # the first: one-sided
        previous, current = current, frame
    if previous is None:
        raise UsageError("velocities: needs at least two frames")
    yield finished(previous, current, current)


def _frame_number(value) -> float:
    return finite_number("frames", value, error=UsageError)


def write_frames(
    output,
    mesh,
    frames: Iterable[Frame],
    *,
    fps: float = 24.0,
    colors=None,
    on_frame: Callable[[Frame], None] | None = None,
    capture_form: str | None = None,
    frame_numbers: list[float] | None = None,
    overlap: bool = True,
) -> list[Path]:
    """Write frames through the output's writer (:data:`warp_skin.pipeline.writers.WRITERS`): one USD point
    cache (``.usd``/``.usda``/``.usdc``), one Alembic cache (``.abc``), or one OBJ, PLY, Houdini or
    ``.npz`` file per frame.

    Args:
        output: the file, or a pattern with ``$F``/``$F4``/``$FF`` for one file per frame; missing
            folders are created (as Houdini's ROPs do).
        mesh: the (combined) rest mesh whose structure is written.
        frames: from :func:`animate_frames`; a frame a file is released (:meth:`Frame.release`) once
            its file is written, so ``animate_frames(reuse_buffers=Writer.frames_held)`` may reuse its
            arrays (a sequence's frames are not released).
        fps: the USD stage's frames per second.
        colors: shape [point_count, 3], floats in [0, 1], written as PLY vertex colours.
        on_frame: called after each frame is written (a progress bar).
        capture_form: a Houdini output's capture form (see :func:`warp_skin.save_mesh`).
        frame_numbers: every frame number ``frames`` gives, when known (an Alembic cache of frames that
            are not evenly spaced gets an acyclic time sampling from them).
        overlap: write on writer threads while this thread computes the next frames
            (:mod:`warp_skin.pipeline.overlap`), so that a run takes about as long as the slower of the
            two; False writes each frame here, between the frames. ``on_frame`` is called here either
            way (for a sequence file, as each frame is handed to its writer).

    Returns:
        the files written.
    """
    from .overlap import write_each
    from .writers import writer_for

    output = Path(output)
    writer = writer_for(output)
    writer.check()  # a missing extra refused before the first frame is computed
    options = writer.prepare(mesh, colors=colors, capture_form=capture_form)  # here, before writer threads
    if writer.sequence:
        return _write_sequence(writer, output, mesh, frames, fps, on_frame, frame_numbers, overlap)
    written = []

    def write(frame: Frame) -> Path:
        target = Path(expand_frame_tokens(str(output), frame.frame))
        make_folders(target)
        writer.write_frame(target, mesh, frame, options)
        frame.release()  # written: its arrays may take a later batch (animate_frames' reuse_buffers)
        return target

    def done(frame: Frame, target: Path) -> None:
        written.append(target)
        if on_frame is not None:
            on_frame(frame)

    if overlap:
        write_each(frames, write, done=done)
    else:
        iterator = iter(frames)
        try:
            for frame in iterator:
                done(frame, write(frame))
        finally:
            if hasattr(iterator, "close"):
                iterator.close()
    return written


def _write_sequence(writer, output: Path, mesh, frames, fps, on_frame, frame_numbers, overlap: bool) -> list[Path]:
    """A sequence writer's one file (USD, Alembic) from the frames, written on a thread of its own while
    the frames are computed here (``overlap``), or here between them."""
    from .overlap import write_sequence

    make_folders(output)
    iterator = iter(frames)
    first = next(iterator, None)
    if first is None:
        raise UsageError(f"{output}: no frames to write")
    # USD and Alembic vertex normals are one per point: an OBJ's vn list (per face corner) is not written.
    with_normals = first.normals is not None and len(first.normals) == len(first.points)

    def every() -> Iterator[Frame]:
        try:
            yield first
            yield from iterator
        finally:
            if hasattr(iterator, "close"):
                iterator.close()

    def consume(sequence: Iterable[Frame]) -> None:
        samples = (
            (f.frame, f.points, {"normals": f.normals if with_normals else None, "velocities": f.velocities})
            for f in sequence
        )
        writer.write_sequence(output, mesh, samples, fps, frame_numbers)

    if overlap:
        write_sequence(every(), consume, handed=on_frame)
        return [output]

    def counted() -> Iterator[Frame]:
        for frame in every():
            yield frame
            if on_frame is not None:
                on_frame(frame)

    frames_here = counted()
    try:
        consume(frames_here)
    finally:
        frames_here.close()
    return [output]


def animate(
    points, capture: Capture, rig: Rig, frames: Iterable[float], *, batch: int = 1, device=None, **options
) -> Iterator[tuple[float, np.ndarray]]:
    """Yield ``(frame, deformed points [point_count, 3])`` for each frame of a rig, ``batch`` frames a call.

    Args:
        points: shape [point_count, 3], the rest points the capture was made for.
        capture: their capture, made for this rig (its ``pCaptPath`` are the rig's region paths).
        rig: the bones and their animation channels.
        frames: frame numbers (fractional frames allowed).
        batch: frames deformed together in one call (a pose axis), a speed-up for many small frames.
        device: Warp device.
        **options: ``method``, ``blend``, ``normalize``, ``group``, as for :meth:`Deformer.deform`.
    """
    from ..io.mesh import Mesh

    unknown = sorted(set(options) - {"method", "blend", "normalize", "group", "threads"})
    if unknown:
        raise UsageError(f"animate: unknown option {unknown[0]!r}")
    mesh = Mesh(points=np.asarray(points, dtype=np.float64).reshape(-1, 3), faces=np.zeros((0, 3), dtype=np.int64))
    source = RigSource(mesh, capture, rig)
    for frame in animate_frames(source, list(frames), batch=batch, device=device, normals=False, **options):
        yield frame.frame, frame.points


def weight_colors(capture: Capture) -> np.ndarray:
    """shape [point_count, 3] colours in [0, 1]: each region a colour, blended by weight (as Houdini shows it)."""
    golden = 0.61803398875
    hues = (np.arange(capture.region_count) * golden) % 1.0
    palette = np.stack([_hsv_to_rgb(h, 0.75, 1.0) for h in hues]) if capture.region_count else np.zeros((0, 3))
    used = capture.indices >= 0
    weights = np.where(used, capture.weights, 0.0)
    sums = weights.sum(axis=1, keepdims=True)
    weights = weights / np.where(sums > 0, sums, 1.0)
    if not capture.region_count:
        return np.zeros((capture.point_count, 3))
    colors = np.einsum("nk,nkc->nc", weights, palette[np.where(used, capture.indices, 0)])
    colors[sums[:, 0] <= 0] = 0.2  # uncaptured: dark grey
    return colors


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])
