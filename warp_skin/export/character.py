"""Skinned characters out: a source's skins, their capture and their animation as joints, weights and
animation that a reader deforms itself, rather than a baked cache.

What every format writes, made here once (:func:`character`): per skin, one joint per capture region (the
``pCaptPath`` entry made a name), in the source's hierarchy where it has one (a glTF skin's nodes, a
KineFX capture's ``capt_parents``), else all of them roots; the joints' world-space bind transforms (the
regions' capture-time world transforms, the inverse of ``pCaptData``'s matrix) and their world transform
at every frame; the influences, normalized, K a point; blend shape weights at every frame. A point no
region weighs (its weights sum to 0) stays at rest, as the kernels leave it: it is bound to one more
joint, ``rest``, that never moves.

Each joint's scale at the first frame is taken out of its bind and its frames (the skinning transforms
``inv(bind) . joint`` are unchanged): for roots, its whole stretch (the symmetric factor of its polar
decomposition), so that a region whose capture transform scales or shears (Houdini's capture regions
may) and then moves rigidly becomes a rotation and translation with a scale of exactly 1 (UsdSkel keeps
scales in half precision); in a hierarchy, its uniform scale, which leaves each joint's transform
relative to its parent the source's, uniformly scaled (a stretch taken out would shear it).

What a translate/rotate/scale joint cannot hold is refused by name, never approximated: a joint
transform that shears after that, and a source's object transform (the joints are written in world
space).

The writers are :mod:`.usd_skel` and :mod:`.gltf`; :mod:`.skinned` maps an output's suffix to them.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UsageError

__all__ = ["ClipTrack", "ExportReport", "SkinTrack", "character", "local_xforms"]

SHEAR_TOLERANCE = 1e-5
"""Largest difference, relative to the matrix's size, between a joint transform and its translate,
rotate, scale recomposition as the formats store it (float32 translations and rotations, half scales)."""


@dataclass
class ExportReport:
    """What an export wrote: the file, each skin's mesh and skeleton (prim paths or node names), the
    frames of each clip."""

    path: Path
    meshes: list[str] = field(default_factory=list)
    skeletons: list[str] = field(default_factory=list)
    frames: list[float] = field(default_factory=list)
    clips: dict[str, list[float]] = field(default_factory=dict)


@dataclass(eq=False)
class SkinTrack:
    """One skin as joints and influences.

    Attributes:
        skin: the source's :class:`~warp_skin.pipeline.animation.Skin`.
        name: a name unique among the skins (letters, digits, ``_``).
        joints: one unique name a joint: the regions', then ``rest`` where a point needs it, each parent
            before its children.
        parents: shape [joints], int64: each joint's parent joint (-1: a root).
        bind: shape [joints, 4, 4], float64, each joint's bind-time world transform (row vectors).
        indices: shape [points, K], int32, joint indices (unused slots: joint 0 at weight 0).
        weights: shape [points, K], float32, summing to 1 a point.
        held: shape [joints, 4, 4], the first frame's stretches taken out of every frame.
    """

    skin: object
    name: str
    joints: list[str]
    parents: np.ndarray
    bind: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    held: np.ndarray


@dataclass(eq=False)
class ClipTrack:
    """One clip of every skin.

    Attributes:
        name: the clip's name.
        frames: its frame numbers (time codes).
        xforms: per skin, shape [frames, joints, 4, 4]: each joint's world transform a frame, its stretch
            at the character's first frame taken out.
        shape_weights: per skin, shape [frames, shapes] float32, or None for a skin without blend shapes.
    """

    name: str
    frames: list[float]
    xforms: list[np.ndarray]
    shape_weights: list[np.ndarray | None]


def prim_name(text: str, taken: set[str]) -> str:
    """``text`` as a USD prim name (letters, digits, ``_``; not starting with a digit), unique in ``taken``."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", str(text)).strip("_") or "mesh"
    if name[0].isdigit():
        name = f"_{name}"
    unique, n = name, 1
    while unique in taken:
        unique, n = f"{name}_{n}", n + 1
    taken.add(unique)
    return unique


def _influences(capture) -> tuple[np.ndarray, np.ndarray, bool]:
    """(joint indices [N, K] int32, weights [N, K] float32 normalized, whether a point needs the rest
    joint): unused slots (index -1) get joint 0 at weight 0; a point of no weight gets the rest joint
    (index ``region_count``) at weight 1."""
    indices = np.asarray(capture.indices, dtype=np.int64)
    weights = np.where(indices >= 0, np.asarray(capture.weights, dtype=np.float64), 0.0)
    weights = np.maximum(weights, 0.0)
    totals = weights.sum(axis=1)
    unweighted = totals <= 0
    weights = weights / np.where(unweighted, 1.0, totals)[:, None]
    indices = np.where(indices >= 0, indices, 0)
    if unweighted.any():
        indices[unweighted, 0] = capture.region_count
        weights[unweighted, 0] = 1.0
    return indices.astype(np.int32), weights.astype(np.float32), bool(unweighted.any())


def stretch_matrices(xforms: np.ndarray) -> np.ndarray:
    """shape [R, 4, 4]: each transform's stretch ``S``, its 3x3 ``L = S . Q`` split into a symmetric ``S``
    and a rotation ``Q`` (the polar decomposition, row vectors: the stretch applies first; a mirroring
    transform's ``S`` holds the mirror), with no translation. ``inv(S) . transform`` is rigid."""
    u, sigma, vt = np.linalg.svd(xforms[:, :3, :3])
    mirrored = np.linalg.det(u @ vt) < 0
    u[mirrored, :, 2] *= -1.0  # Q = U . V^T a rotation; S = U . diag(sigma) . U^T keeps the mirror
    sigma[mirrored, 2] *= -1.0
    matrices = np.tile(np.eye(4), (len(xforms), 1, 1))
    matrices[:, :3, :3] = np.einsum("rij,rj,rkj->rik", u, sigma, u)
    return matrices


def uniform_scale_matrices(xforms: np.ndarray) -> np.ndarray:
    """shape [R, 4, 4]: each transform's uniform scale, ``c . I`` with ``c`` the cube root of its 3x3's
    determinant (negative for a mirroring transform), with no translation. Taken out of joints in a
    hierarchy, it leaves each joint's transform relative to its parent the source's, uniformly scaled
    (a stretch taken out would shear it)."""
    determinants = np.linalg.det(xforms[:, :3, :3])
    scales = np.cbrt(np.where(determinants != 0, determinants, 1.0))
    matrices = np.tile(np.eye(4), (len(xforms), 1, 1))
    matrices[:, [0, 1, 2], [0, 1, 2]] = scales[:, None]
    return matrices


def check_decomposable(xforms: np.ndarray, recomposed: np.ndarray, joints: list[str], where: str) -> None:
    """Refuse the frame if a joint's transform is not its translate/rotate/scale recomposition (shear)."""
    scale = np.maximum(np.abs(xforms).max(axis=(1, 2)), 1.0)
    error = np.abs(xforms - recomposed).max(axis=(1, 2)) / scale
    worst = int(np.argmax(error))
    if error[worst] > SHEAR_TOLERANCE:
        raise UsageError(
            f"{where}: joint {joints[worst]!r} has a transform a skinned character's joint cannot hold (shear, "
            f"or a changing scale half precision rounds: its translate/rotate/scale is {error[worst]:.2g} of its "
            "size away)"
        )


def _clip_sources(source, clips: Sequence[str] | None) -> list[tuple[str, object]]:
    """(clip name, pose source) for each clip: a glTF source's named clips, else the source itself."""
    if clips is None:
        return [(getattr(source, "clip", None) or "animation", source)]
    if not hasattr(source, "for_clip"):
        raise UsageError("clips: only a glTF source has clips to choose from")
    if not clips:
        raise UsageError("clips: no clips to export")
    return [(clip, source.for_clip(clip)) for clip in clips]


def character(
    source, frames=None, clips: Sequence[str] | None = None, *, hierarchy: bool = True
) -> tuple[list[SkinTrack], list[ClipTrack]]:
    """Every skin of ``source`` as joints and influences, and each clip's joint transforms and shape
    weights; every pose is computed and checked before any file is made.

    Args:
        source: a pose source (its ``skins``, ``poses(frame)``, ``default_frames()``, and
            ``shape_weights(frame)`` where it has blend shapes).
        frames: frame numbers to sample; None is each clip's own range.
        clips: for a glTF source, the clips to write (each its own range when ``frames`` is None); None:
            the source's own.
        hierarchy: the joints keep the source's hierarchy (a skin's ``parents``); False: every joint a root.

    Raises:
        UsageError: no frames, an object transform, a joint with shear.
    """
    clip_tracks = []
    for clip, clip_source in _clip_sources(source, clips):
        frame_list = [float(f) for f in (clip_source.default_frames() if frames is None else frames)]
        if not frame_list:
            raise UsageError(f"frames: no frames to export ({clip})")
        poses = [clip_source.poses(frame) for frame in frame_list]
        for frame, pose in zip(frame_list, poses, strict=True):
            for skin, (_, object_xform) in zip(source.skins, pose, strict=True):
                if object_xform is not None and not np.allclose(object_xform, np.eye(4)):
                    raise UsageError(
                        f"{skin.name}: frame {frame:g} has an object transform, which a skinned character's "
                        "world-space joints cannot hold"
                    )
        xforms = [
            np.stack([skin.capture.resolve_xforms(pose[number][0]) for pose in poses])
            for number, skin in enumerate(source.skins)
        ]
        weights = []
        for number, skin in enumerate(source.skins):
            if skin.shapes is None:
                weights.append(None)
                continue
            rows = [clip_source.shape_weights(frame)[number] for frame in frame_list]
            weights.append(
                np.stack(
                    [
                        np.zeros(skin.shapes.shape_count, np.float32)
                        if row is None
                        else skin.shapes.resolve_weights(row)[0]
                        for row in rows
                    ]
                ).astype(np.float32)
            )
        clip_tracks.append(ClipTrack(clip, frame_list, xforms, weights))
    skins, taken = [], set()
    for number, skin in enumerate(source.skins):
        name = prim_name(skin.name, taken)
        taken.add(f"{name}_skeleton")
        joint_names: set[str] = set()
        joints = [prim_name(p, joint_names) for p in skin.capture.paths]
        indices, weights, needs_rest = _influences(skin.capture)
        bind = np.linalg.inv(np.asarray(skin.capture.rest_inverse, dtype=np.float64))
        regions = skin.capture.region_count
        parents = np.full(regions, -1, np.int64) if skin.parents is None or not hierarchy else skin.parents
        if needs_rest:
            joints.append(prim_name("rest", joint_names))
            bind = np.concatenate([bind, np.eye(4)[None]])
            parents = np.append(parents, -1)
            for track in clip_tracks:
                still = np.broadcast_to(np.eye(4), (len(track.frames), 1, 4, 4))
                track.xforms[number] = np.concatenate([track.xforms[number], still], axis=1)
        order = _parents_first(parents)  # UsdSkel's joint order: a parent before its children
        place = np.empty_like(order)
        place[order] = np.arange(len(order))
        joints, bind, indices = [joints[j] for j in order], bind[order], place[indices].astype(np.int32)
        parents = np.where(parents[order] >= 0, place[np.maximum(parents[order], 0)], -1)
        first = clip_tracks[0].xforms[number][0][order]
        held = uniform_scale_matrices(first) if np.any(parents >= 0) else stretch_matrices(first)
        unheld = np.linalg.inv(held)
        for track in clip_tracks:
            track.xforms[number] = unheld[None] @ track.xforms[number][:, order]
        skins.append(SkinTrack(skin, name, joints, parents, unheld @ bind, indices, weights, held))
    return skins, clip_tracks


def _parents_first(parents: np.ndarray) -> np.ndarray:
    """shape [J]: the joints reordered so that each parent comes before its children (roots in their
    order, each followed depth first by its children in theirs)."""
    children = [[] for _ in parents]
    for joint, parent in enumerate(parents):
        if parent >= 0:
            children[parent].append(joint)
    order, stack = [], [j for j in reversed(range(len(parents))) if parents[j] < 0]
    while stack:
        joint = stack.pop()
        order.append(joint)
        stack.extend(reversed(children[joint]))
    return np.asarray(order, dtype=np.int64)


def local_xforms(xforms: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """shape [..., J, 4, 4]: each joint's transform relative to its parent's, ``world . inv(parent world)``
    (row vectors), from world transforms [..., J, 4, 4]; a root's is its world transform."""
    has_parent = parents >= 0
    local = np.array(xforms, dtype=np.float64)
    if has_parent.any():
        parent_worlds = xforms[..., np.maximum(parents, 0), :, :][..., has_parent, :, :]
        local[..., has_parent, :, :] = xforms[..., has_parent, :, :] @ np.linalg.inv(parent_worlds)
    return local
