"""Skinned characters as glTF 2.0 (``.glb``, or ``.gltf`` beside its ``.bin``), written through pygltflib:
the joints, influences and clips of :func:`~warp_skin.export.character.character`, which a glTF viewer
(three.js, Blender, a game engine) skins itself.

The layout:

- per skin a ``<skin>_skeleton`` node at the scene's root, with no transform, and under it one node a
  joint, nested as the source's hierarchy (all children of the skeleton node without one), its rest
  translation, rotation and scale its first frame's, relative to its parent;
- one mesh node a skin, with no transform of its own (glTF ignores a skinned mesh node's), its mesh one
  triangle primitive: ``POSITION`` (rest points, with ``min``/``max``), ``NORMAL`` where the mesh has
  point normals, ``TEXCOORD_0`` where the source has UVs a point, ``JOINTS_0``/``WEIGHTS_0`` (and
  ``_1``, ... for more than four influences: glTF's sets of four; three.js reads the first), one morph
  target a blend shape target (``POSITION`` and ``NORMAL`` deltas, their names in
  ``extras.targetNames``, default weights 0): a shape's in-betweens are targets of their own, weighted
  at every frame as UsdSkel weighs them (piecewise linear in the shape's weight), which is the shape
  exactly at the frames (between frames a viewer interpolates each target's weight);
- one ``skin`` a mesh: its joints and their ``inverseBindMatrices``;
- one ``animation`` a clip: translation, rotation and scale samplers (LINEAR) for each joint at every
  frame, and the morph weights of each mesh with blend shapes; the clip's first frame at time 0, a frame
  every 1/fps seconds (glTF's clips start at 0, so frame numbers become times from the clip's start).

What glTF cannot hold is refused by name: dual quaternion skinning (glTF skins linearly), and what
:func:`~warp_skin.export.character.character` refuses.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path, make_folders
from ..device.shapes import target_weights
from ..errors import UsageError, require
from ..model.xforms import matrix_quats, trs_matrices
from .character import ExportReport, character, check_decomposable, local_xforms

__all__ = ["GLTF_EXPORT_SUFFIXES", "export_gltf"]

GLTF_EXPORT_SUFFIXES = (".glb", ".gltf")
"""The glTF files :func:`export_gltf` writes."""

_FLOAT, _UNSIGNED_SHORT, _UNSIGNED_INT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


class _Binary:
    """The one buffer of the file: accessors appended, each in its own 4-byte aligned buffer view."""

    def __init__(self, gltf):
        self.gltf = gltf
        self.chunks: list[bytes] = []
        self.size = 0

    def accessor(self, values: np.ndarray, kind: str, *, target: int | None = None, bounds: bool = False) -> int:
        """Append ``values`` (float32, uint16 or uint32; shape [count] or [count, width]) as an accessor of
        type ``kind`` (``"SCALAR"``, ``"VEC3"``, ``"MAT4"``, ...); its index."""
        import pygltflib

        values = np.ascontiguousarray(values)
        component = {np.float32: _FLOAT, np.uint16: _UNSIGNED_SHORT, np.uint32: _UNSIGNED_INT}[values.dtype.type]
        data = values.tobytes()
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data), target=target)
        )
        self.chunks.append(data + b"\0" * (-len(data) % 4))
        self.size += len(self.chunks[-1])
        rows = values.reshape(len(values), -1)
        self.gltf.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                componentType=component,
                count=len(values),
                type=kind,
                min=rows.min(axis=0).tolist() if bounds and len(rows) else None,
                max=rows.max(axis=0).tolist() if bounds and len(rows) else None,
            )
        )
        return len(self.gltf.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def joint_trs(
    xforms: np.ndarray, joints: list[str], where: str, frames: list[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(translations [F, J, 3], unit quaternions [F, J, 4] x, y, z, w, scales [F, J, 3]) of row-vector
    joint transforms [F, J, 4, 4] at ``frames`` (glTF's column-vector ``T . R . S``); quaternions kept on
    one hemisphere along the frames, so that interpolation between frames turns the short way.

    Raises:
        UsageError: a transform that is not a translate/rotate/scale (shear), named by ``where``, frame
            and joint.
    """
    linear = xforms[..., :3, :3]
    scales = np.linalg.norm(linear, axis=-1)
    scales = np.where(scales > 0, scales, 1.0)
    scales[..., 0] *= np.where(np.linalg.det(linear) < 0, -1.0, 1.0)
    quats = matrix_quats(linear / scales[..., None])
    translations = xforms[..., 3, :3]
    recomposed = trs_matrices(translations, quats, scales)
    for frame, matrices, again in zip(frames, xforms, recomposed, strict=True):
        check_decomposable(matrices, again, joints, f"{where}: frame {frame:g}")
    for f in range(1, len(quats)):
        quats[f] *= np.where((quats[f] * quats[f - 1]).sum(axis=-1) < 0, -1.0, 1.0)[:, None]
    return translations, quats, scales


def _primitive(binary: _Binary, track) -> dict:
    """The attributes of a skin's primitive (rest points, normals, joints and weights in sets of four)."""
    mesh = track.skin.mesh
    attributes = {
        "POSITION": binary.accessor(np.asarray(mesh.points, np.float32), "VEC3", target=_ARRAY_BUFFER, bounds=True)
    }
    if mesh.has_point_normals and len(mesh.normals) == mesh.point_count:
        normals = np.asarray(mesh.normals, np.float64)
        lengths = np.linalg.norm(normals, axis=1, keepdims=True)
        unit = np.where(lengths > 0, normals / np.where(lengths > 0, lengths, 1.0), [[0.0, 0.0, 1.0]])
        attributes["NORMAL"] = binary.accessor(unit.astype(np.float32), "VEC3", target=_ARRAY_BUFFER)
    if track.skin.uvs is not None:  # glTF's UV origin is the top left
        uvs = np.asarray(track.skin.uvs, np.float64)
        attributes["TEXCOORD_0"] = binary.accessor(
            np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]]).astype(np.float32), "VEC2", target=_ARRAY_BUFFER
        )
    count, size = track.indices.shape
    width = -(-size // 4) * 4
    indices = np.zeros((count, width), np.uint16)
    weights = np.zeros((count, width), np.float32)
    indices[:, :size], weights[:, :size] = track.indices, track.weights
    for k in range(width // 4):
        window = slice(4 * k, 4 * k + 4)
        attributes[f"JOINTS_{k}"] = binary.accessor(indices[:, window], "VEC4", target=_ARRAY_BUFFER)
        attributes[f"WEIGHTS_{k}"] = binary.accessor(weights[:, window], "VEC4", target=_ARRAY_BUFFER)
    return attributes


def _morph_targets(binary: _Binary, shapes) -> tuple[list[dict], list[str]]:
    """(attributes, names): one morph target a shape target (a shape's primary and each in-between, in
    order), dense POSITION (and NORMAL) deltas; named as the shape, an in-between ``<shape>@<weight>``."""
    targets, names = [], []
    for shape in shapes.shapes:
        for target in shape.targets:
            rows = np.arange(shapes.point_count) if target.indices is None else np.asarray(target.indices, np.int64)
            attributes = {}
            for name, values in (("POSITION", target.offsets), ("NORMAL", target.normal_offsets)):
                if values is None:
                    continue
                dense = np.zeros((shapes.point_count, 3), np.float32)
                dense[rows] = np.asarray(values, np.float32).reshape(-1, 3)
                attributes[name] = binary.accessor(dense, "VEC3", target=_ARRAY_BUFFER, bounds=name == "POSITION")
            targets.append(attributes)
            names.append(shape.name if target.weight == 1.0 else f"{shape.name}@{target.weight:g}")
    return targets, names


def export_gltf(
    source, path, frames=None, *, fps: float | None = None, method: str = "linear", clips=None, hierarchy: bool = True
) -> ExportReport:
    """Write ``source``'s skins as a glTF character (see the module docstring for its layout).

    Args:
        source: a pose source (:class:`~warp_skin.pipeline.animation.RigSource`,
            :class:`~warp_skin.pipeline.animation.GltfSource`, :class:`~warp_skin.pipeline.animation.UsdSource`,
            :class:`~warp_skin.pipeline.animation.PoseSequenceSource`, ...).
        path: ``.glb`` (one binary file), or ``.gltf`` (JSON, its buffer in ``<stem>.bin`` beside it);
            written atomically, missing folders created.
        frames: frame numbers to sample; None is each clip's own range.
        fps: frames per second of the animations' sampling; None is the source's (24 without one).
        method: ``"linear"``: glTF skins linearly (``"dual_quaternion"`` is refused by name, as is a
            skin whose file asks for it).
        clips: a glTF source's clips, one animation each; None: the source's own.
        hierarchy: keep the source's joint hierarchy; False: every joint a child of the skeleton node.

    Returns:
        an :class:`~warp_skin.export.character.ExportReport` (its ``meshes`` and ``skeletons`` the node names).
    """
    require("pygltflib", "gltf", "glTF export")
    import pygltflib

    path = Path(path)
    if path.suffix.lower() not in GLTF_EXPORT_SUFFIXES:
        raise UsageError(f"path: {path}: a glTF character is .glb or .gltf")
    if method != "linear":
        raise UsageError(
            f"method: {method!r}: glTF skins by linear blending only (export UsdSkel for dual quaternions)"
        )
    skins, clip_tracks = character(source, frames, clips, hierarchy=hierarchy)
    for track in skins:
        if track.skin.method not in (None, "linear"):
            raise UsageError(
                f"{track.skin.name}: skins by {track.skin.method}, which glTF cannot ask for (it skins linearly)"
            )
    fps = float(fps or getattr(source, "fps", None) or 24.0)
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator="warp_skin"), scene=0)
    gltf.bufferViews, gltf.accessors = [], []
    binary = _Binary(gltf)
    roots, joint_nodes, mesh_nodes = [], [], []
    report = ExportReport(path=path, frames=clip_tracks[0].frames)
    for number, track in enumerate(skins):
        first = clip_tracks[0]
        first_local = local_xforms(first.xforms[number][:1], track.parents)
        rest = joint_trs(first_local, track.joints, track.skin.name, first.frames[:1])
        translations, rotations, scales = (values[0] for values in rest)
        nodes = []
        for j, joint in enumerate(track.joints):
            gltf.nodes.append(
                pygltflib.Node(
                    name=f"{track.name}_{joint}",
                    translation=translations[j].tolist(),
                    rotation=rotations[j].tolist(),
                    scale=scales[j].tolist(),
                )
            )
            nodes.append(len(gltf.nodes) - 1)
            if track.parents[j] >= 0:
                parent = gltf.nodes[nodes[track.parents[j]]]
                parent.children = [*(parent.children or []), nodes[-1]]
        inverse_binds = np.linalg.inv(track.bind).astype(np.float32)  # row-major rows = glTF's columns
        inverse_binds[:, :3, 3], inverse_binds[:, 3, 3] = 0.0, 1.0  # affine exactly, as glTF requires
        roots_of_skin = [node for node, parent in zip(nodes, track.parents, strict=True) if parent < 0]
        gltf.nodes.append(pygltflib.Node(name=f"{track.name}_skeleton", children=roots_of_skin))
        skeleton = len(gltf.nodes) - 1
        gltf.skins.append(
            pygltflib.Skin(
                name=track.name,
                joints=nodes,
                skeleton=skeleton,
                inverseBindMatrices=binary.accessor(inverse_binds, "MAT4"),
            )
        )
        faces = np.asarray(track.skin.mesh.faces, np.uint32).reshape(-1)
        primitive = pygltflib.Primitive(
            attributes=pygltflib.Attributes(**_primitive(binary, track)), mode=4 if len(faces) else 0
        )  # a mesh without faces is a point cloud (mode POINTS)
        if len(faces):
            primitive.indices = binary.accessor(faces, "SCALAR", target=_ELEMENT_ARRAY_BUFFER)
        mesh = pygltflib.Mesh(name=track.name, primitives=[primitive])
        shapes = track.skin.shapes
        if shapes is not None:
            targets, names = _morph_targets(binary, shapes)
            primitive.targets = [pygltflib.Attributes(**t) for t in targets]
            mesh.weights = [0.0] * len(targets)
            mesh.extras = {"targetNames": names}
        gltf.meshes.append(mesh)
        gltf.nodes.append(pygltflib.Node(name=track.name, mesh=len(gltf.meshes) - 1, skin=len(gltf.skins) - 1))
        mesh_nodes.append(len(gltf.nodes) - 1)
        joint_nodes.append(nodes)
        roots.extend([skeleton, mesh_nodes[-1]])
        report.meshes.append(track.name)
        report.skeletons.append(f"{track.name}_skeleton")
    for clip in clip_tracks:
        times = ((np.asarray(clip.frames, np.float64) - clip.frames[0]) / fps).astype(np.float32)
        if np.any(np.diff(times) <= 0):
            raise UsageError(f"frames: {clip.name}: frames must increase (glTF samples are in time order)")
        animation = pygltflib.Animation(name=clip.name, samplers=[], channels=[])
        time_accessor = binary.accessor(times, "SCALAR", bounds=True)

        def channel(values, kind, node, path_name, animation=animation, time_accessor=time_accessor):
            output = binary.accessor(np.ascontiguousarray(values, np.float32), kind)
            animation.samplers.append(
                pygltflib.AnimationSampler(input=time_accessor, output=output, interpolation="LINEAR")
            )
            animation.channels.append(
                pygltflib.AnimationChannel(
                    sampler=len(animation.samplers) - 1,
                    target=pygltflib.AnimationChannelTarget(node=node, path=path_name),
                )
            )

        for number, track in enumerate(skins):
            where = f"{track.skin.name}: {clip.name}" if len(clip_tracks) > 1 else track.skin.name
            local = local_xforms(clip.xforms[number], track.parents)
            translations, rotations, scales = joint_trs(local, track.joints, where, clip.frames)
            for j, node in enumerate(joint_nodes[number]):
                channel(translations[:, j], "VEC3", node, "translation")
                channel(rotations[:, j], "VEC4", node, "rotation")
                channel(scales[:, j], "VEC3", node, "scale")
            if clip.shape_weights[number] is not None:
                weights = target_weights(track.skin.shapes, clip.shape_weights[number])
                channel(weights.reshape(-1), "SCALAR", mesh_nodes[number], "weights")
        gltf.animations.append(animation)
        report.clips[clip.name] = clip.frames
    gltf.scenes = [pygltflib.Scene(name=str(getattr(source, "name", "character")), nodes=roots)]
    blob = binary.blob()
    make_folders(path)
    if path.suffix.lower() == ".glb":
        gltf.buffers = [pygltflib.Buffer(byteLength=len(blob))]
        gltf.set_binary_blob(blob)
        with atomic_path(path) as temporary:
            gltf.save_binary(str(temporary))
        return report
    bin_path = path.with_suffix(".bin")
    gltf.buffers = [pygltflib.Buffer(byteLength=len(blob), uri=bin_path.name)]
    with atomic_path(path) as temporary, atomic_path(bin_path) as temporary_bin:
        temporary_bin.write_bytes(blob)
        temporary.write_text(gltf.gltf_to_json())
    return report
