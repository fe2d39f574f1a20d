"""KineFX skeletons: a joint a point, ``name`` and ``transform`` (3x3) with ``P``, parents by
polylines; read as poses and rest transforms, written as Houdini writes them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import (
    CaptureError,
    GeometryFormatError,
    MissingPackageError,
    RigError,
    UsageError,
)
from ...model.capture import Capture, region_parents
from .bjson import Flat
from .geometry import GeometryFile, read_geometry, write_geometry


# --- KineFX skeletons -----------------------------------------------------------------------------
def skeleton_geometry(names, xforms, parents=None) -> GeometryFile:
    """A KineFX skeleton: one point per joint (string ``name``, 3x3 ``transform``, ``P``: the joint's world
    transform, row vectors) and, where ``parents`` is given, a two-point polyline from each parent to its
    child, as Houdini's Rig SOPs lay skeletons out.

    Args:
        names: the joints' names, one a joint.
        xforms: shape [joint_count, 4, 4], world transforms (affine, row vectors).
        parents: one parent index a joint (-1: a root), or None for joints with no hierarchy.
    """
    xforms = np.asarray(xforms, dtype=np.float64).reshape(-1, 4, 4)
    names = [str(n) for n in names]
    if len(names) != len(xforms):
        raise UsageError(f"skeleton: {len(names)} names for {len(xforms)} transforms")
    geometry = GeometryFile.from_mesh(xforms[:, 3, :3], np.zeros((0, 3), dtype=np.int64))
    geometry.set_numeric("point", "transform", xforms[:, :3, :3].reshape(-1, 9).astype(np.float32))
    geometry.set_string("point", "name", names)
    if parents is not None:
        parents = np.asarray(parents, dtype=np.int64).reshape(-1)
        if len(parents) != len(names) or np.any(parents >= len(names)) or np.any(parents < -1):
            raise UsageError(f"skeleton: parents {parents.tolist()[:8]} do not index {len(names)} joints")
        children = np.nonzero(parents >= 0)[0]
        bones = np.stack([parents[children], children], axis=1).reshape(-1).astype(np.int32)
        tree = geometry.tree
        tree.set("vertexcount", int(bones.size))
        tree.set("primitivecount", len(children))
        tree.set("topology", Flat(["pointref", Flat(["indices", bones])]))
        run = Flat(
            ["startvertex", 0, "nprimitives", len(children), "nvertices_rle", np.array([2, len(children)], np.int32)]
        )
        tree.set("primitives", Flat([Flat([Flat(["type", "PolygonCurve_run"]), run])]) if len(children) else Flat())
    return geometry


def rest_skeleton(
    geometry: GeometryFile, capture: Capture | None = None
) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """A captured skin's rest skeleton: (names, world transforms [joints, 4, 4], parents or None).

    From the detail arrays a KineFX capture carries (``capt_names``, ``capt_parents``, ``capt_xforms``:
    each joint's rest world matrix, 16 floats row-major) when present; else one joint a region, named as its
    ``pCaptPath`` entry, at the inverse of its ``pCaptData`` matrix, with no hierarchy.
    """
    names = geometry.string_arrays("detail", "capt_names")
    if names is not None:
        names = names[0]
        xforms = geometry.arrays("detail", "capt_xforms")
        parents = geometry.arrays("detail", "capt_parents")
        if xforms is None or xforms[0].size != 16 * len(names):
            raise GeometryFormatError(
                f"detail attribute capt_xforms: needs 16 floats for each of the {len(names)} capt_names"
            )
        parents = None if parents is None else parents[0].reshape(-1).astype(np.int64)
        if parents is not None and (len(parents) != len(names) or parents.max(initial=-1) >= len(names)):
            raise GeometryFormatError(
                f"detail attribute capt_parents: {len(parents)} parents for {len(names)} capt_names"
            )
        return names, xforms[0].reshape(-1, 4, 4).astype(np.float64), parents
    capture = geometry.capture() if capture is None else capture
    if capture is None:
        raise GeometryFormatError("no capture (boneCapture) and no capt_names: nothing to make a rest skeleton of")
    return list(capture.paths), np.linalg.inv(capture.rest_inverse), None


@dataclass(frozen=True)
class Skeleton:
    """A KineFX skeleton: joints with names and world transforms, and their hierarchy.

    Attributes:
        names: one name a joint.
        xforms: shape [joint_count, 4, 4], world transforms, row vectors (``P`` in the last row).
        parents: shape [joint_count], int64, each joint's parent (-1: a root), or None without hierarchy.
    """

    names: list
    xforms: np.ndarray
    parents: np.ndarray | None = None


def load_skeleton(path) -> Skeleton:
    """A skeleton file's joints (points with ``name``, 3x3 ``transform``, ``P``; parents from its
    two-point polylines); or, for a captured skin, its rest skeleton (see :func:`rest_skeleton`).

    Raises:
        FileFormatError: the file is damaged, or is neither a skeleton nor a captured skin.
    """
    geometry = read_geometry(path)
    try:
        if geometry.capture_form() is not None:
            return Skeleton(*rest_skeleton(geometry))
        names = geometry.string("point", "name")
        rotation = geometry.numeric("point", "transform")
        positions = geometry.numeric("point", "P")
        if names is None or rotation is None or positions is None or rotation.shape[1] != 9:
            raise GeometryFormatError("not a KineFX skeleton (needs point attributes name, transform (3x3) and P)")
        xforms = np.zeros((len(names), 4, 4))
        xforms[:, :3, :3] = rotation.reshape(-1, 3, 3)
        xforms[:, 3, :3], xforms[:, 3, 3] = positions, 1.0
        starts, counts = geometry.polygons(closed_only=False)
        parents = None
        if counts.size:
            if np.any(counts != 2):
                raise GeometryFormatError("a skeleton's primitives are two-point polylines, parent to child")
            vertex_points = geometry.vertex_points()
            parents = np.full(len(names), -1, dtype=np.int64)
            parents[vertex_points[starts + 1]] = vertex_points[starts]
        return Skeleton(list(names), xforms, parents)
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None


def save_skeleton(path, skeleton: Skeleton) -> None:
    """Write a KineFX skeleton (see :func:`skeleton_geometry`) as ``.geo``, ``.bgeo`` or ``.bgeo.sc``."""
    write_geometry(path, skeleton_geometry(skeleton.names, skeleton.xforms, skeleton.parents))


def _joint_of_region(entry: str, joints: dict) -> int | None:
    """The joint (index in ``joints``, name -> index) a region's ``pCaptPath`` entry names: the entry
    itself, its SOP path, or the path's last component without a ``cregion`` suffix
    (``"arm/upper/cregion 0"`` -> ``upper``); None when none matches."""
    candidates = [entry, entry.split(" ")[0]]
    sop = entry.split(" ")[0].rstrip("/")
    parts = [p for p in sop.split("/") if p]
    if parts and parts[-1].startswith("cregion"):
        parts = parts[:-1]
    if parts:
        candidates.append(parts[-1])
    return next((joints[c] for c in candidates if c in joints), None)


def capture_hierarchy(geometry: GeometryFile, capture: Capture) -> np.ndarray | None:
    """shape [region_count], int64: each capture region's parent region (-1: a root), from the detail
    arrays a KineFX capture carries (``capt_names``, ``capt_parents``), regions matched to joints by name
    as :func:`load_skeleton_pose` matches them; None for a capture without them.

    Raises:
        GeometryFormatError: ``capt_parents`` not one index a ``capt_names`` entry, or a cycle.
    """
    names = geometry.string_arrays("detail", "capt_names")
    parents = geometry.arrays("detail", "capt_parents")
    if names is None or parents is None:
        return None
    names, parents = names[0], parents[0].reshape(-1).astype(np.int64)
    if len(parents) != len(names):
        raise GeometryFormatError(f"detail attribute capt_parents: {len(parents)} parents for {len(names)} capt_names")
    joints = {name: i for i, name in enumerate(names)}
    region_joints = [_joint_of_region(entry, joints) for entry in capture.paths]
    try:
        return region_parents([-1 if j is None else j for j in region_joints], parents)
    except CaptureError as error:
        raise GeometryFormatError(f"detail attribute capt_parents: {error}") from None


def load_skeleton_pose(path, capture: Capture) -> np.ndarray:
    """Region world transforms from a KineFX skeleton file: one point per joint (``name``, ``transform``
    3x3, ``P``), joints matched to ``pCaptPath`` entries by name.

    A region matches the joint named as its ``pCaptPath`` entry, or as the entry's last path component
    without a ``cregion`` suffix (``"arm/upper/cregion 0"`` -> ``upper``).

    Returns:
        shape [region_count, 4, 4], row vectors.

    Raises:
        RigError: regions with no joint (named), or a skeleton without the attributes.
    """
    geometry = read_geometry(path)
    try:
        names = geometry.string("point", "name")
        rotation = geometry.numeric("point", "transform")
        positions = geometry.numeric("point", "P")
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None
    if names is None or rotation is None or positions is None or rotation.shape[1] != 9:
        raise RigError(f"{path}: not a KineFX skeleton (needs point attributes name, transform (3x3) and P)")
    joints = {name: i for i, name in enumerate(names)}
    xforms, missing = np.zeros((capture.region_count, 4, 4)), []
    for region, entry in enumerate(capture.paths):
        joint = _joint_of_region(entry, joints)
        if joint is None:
            missing.append(entry)
            continue
        xforms[region, :3, :3] = rotation[joint].reshape(3, 3)
        xforms[region, 3, :3] = positions[joint]
        xforms[region, 3, 3] = 1.0
    if missing:
        shown = ", ".join(repr(m) for m in missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise RigError(f"{path}: no joint for region {shown}")
    return xforms
